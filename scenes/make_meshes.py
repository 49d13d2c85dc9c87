"""Write the planar light meshes used by the scenes (ASCII PLY, flat shaded).

Run: python scenes/make_meshes.py   (writes scenes/meshes/star.ply and scenes/meshes/lshape.ply)
"""
import math
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def write_ply(path, vertices, faces):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
             "property float x", "property float y", "property float z",
             f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{c:.7g}" for c in v) for v in vertices]
    lines += [f"{len(f)} " + " ".join(str(i) for i in f) for f in faces]
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(tmp, path)


def star(points=5, r_out=1.0, r_in=0.4):
    """A star in the z = 0 plane, normal +z: a fan of triangles around the centre."""
    V = [(0.0, 0.0, 0.0)]
    for i in range(2 * points):
        r = r_out if i % 2 == 0 else r_in
        t = math.pi / 2 + i * math.pi / points
        V.append((r * math.cos(t), r * math.sin(t), 0.0))
    K = 2 * points
    F = [(0, 1 + i, 1 + (i + 1) % K) for i in range(K)]
    return V, F


def lshape():
    """An L of three unit squares in the z = 0 plane (centred), normal +z, six triangles."""
    P = [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1), (0, 2), (1, 2)]
    V = [(x - 1.0, y - 1.0, 0.0) for x, y in P]
    F = [(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (3, 4, 7), (3, 7, 6)]
    return V, F


if __name__ == "__main__":
    os.makedirs(os.path.join(HERE, "meshes"), exist_ok=True)
    write_ply(os.path.join(HERE, "meshes", "star.ply"), *star())
    write_ply(os.path.join(HERE, "meshes", "lshape.ply"), *lshape())
    print("wrote scenes/meshes/star.ply, scenes/meshes/lshape.ply")
