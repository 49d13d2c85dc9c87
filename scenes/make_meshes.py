"""Write the planar light meshes used by the scenes (ASCII PLY, flat shaded).

Run: python scenes/make_meshes.py   (writes scenes/meshes/*.ply: the star and L lights, the
occluders of the exact-shadow scenes: a plate with a star-shaped hole, a U-shaped block and an
icosphere of 5120 faces)
"""
import math
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))


def write_ply(path, vertices, faces, binary=False):
    """An ASCII (or, with ``binary``, little-endian binary) PLY file, written to a temporary
    file and renamed."""
    fmt = "binary_little_endian" if binary else "ascii"
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {len(vertices)}",
             "property float x", "property float y", "property float z",
             f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    tmp = path + ".tmp"
    if binary:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(lines) + "\n").encode("ascii"))
            for v in vertices:
                fh.write(struct.pack("<3f", *v))
            for f in faces:
                fh.write(struct.pack(f"<B{len(f)}i", len(f), *f))
    else:
        lines += [" ".join(f"{c:.7g}" for c in v) for v in vertices]
        lines += [f"{len(f)} " + " ".join(str(i) for i in f) for f in faces]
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


def star_hole_plate(points=5, r_plate=1.0, r_out=0.55, r_in=0.25):
    """An open plate (a regular 2 * points-gon of radius r_plate in z = 0, normal +z) with a
    star-shaped hole, triangulated ring by ring (4 * points triangles)."""
    K = 2 * points
    V = []
    for i in range(K):
        t = math.pi / 2 + i * math.pi / points
        V.append((r_plate * math.cos(t), r_plate * math.sin(t), 0.0))
    for i in range(K):
        t = math.pi / 2 + i * math.pi / points
        r = r_out if i % 2 == 0 else r_in
        V.append((r * math.cos(t), r * math.sin(t), 0.0))
    F = []
    for i in range(K):
        j = (i + 1) % K
        F += [(i, j, K + j), (i, K + j, K + i)]
    return V, F


def extrude(poly, parts, z0=0.0, z1=1.0):
    """A closed prism over the counter-clockwise polygon ``poly`` (2-D corners) from z0 to z1;
    ``parts``: convex pieces of it (lists of corner indices, counter-clockwise) for its caps."""
    n = len(poly)
    V = [(x, y, z0) for x, y in poly] + [(x, y, z1) for x, y in poly]
    F = []
    for part in parts:
        for k in range(1, len(part) - 1):
            a, b, c = part[0], part[k], part[k + 1]
            F.append((n + a, n + b, n + c))      # top, normal +z
            F.append((a, c, b))                  # bottom, normal -z
    for i in range(n):
        j = (i + 1) % n
        F += [(i, j, n + j), (i, n + j, n + i)]
    return V, F


def u_block():
    """A U-shaped block (3 x 3 x 1 units, centred, the notch 1 wide and 2 deep): closed and not
    convex, so that it shadows itself."""
    P = [(0, 0), (3, 0), (3, 1), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3), (0, 1)]
    P = [(x - 1.5, y - 1.5) for x, y in P]
    parts = [[0, 1, 2, 5, 6, 9], [5, 2, 3, 4], [9, 6, 7, 8]]
    return extrude(P, parts, -0.5, 0.5)


def icosphere(subdivisions=4):
    """A unit icosphere: an icosahedron subdivided ``subdivisions`` times (20 * 4^s faces)."""
    t = (1 + math.sqrt(5)) / 2
    V = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
         (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    V = [tuple(c / math.sqrt(sum(x * x for x in v)) for c in v) for v in V]
    F = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(subdivisions):
        cache = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = [(p + q) / 2 for p, q in zip(V[a], V[b])]
                r = math.sqrt(sum(x * x for x in m))
                V.append(tuple(x / r for x in m))
                cache[key] = len(V) - 1
            return cache[key]

        G = []
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            G += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        F = G
    return V, F


if __name__ == "__main__":
    os.makedirs(os.path.join(HERE, "meshes"), exist_ok=True)
    write_ply(os.path.join(HERE, "meshes", "star.ply"), *star())
    write_ply(os.path.join(HERE, "meshes", "lshape.ply"), *lshape())
    write_ply(os.path.join(HERE, "meshes", "star_hole_plate.ply"), *star_hole_plate())
    write_ply(os.path.join(HERE, "meshes", "u_block.ply"), *u_block())
    write_ply(os.path.join(HERE, "meshes", "icosphere5120.ply"), *icosphere(4), binary=True)
    print("wrote scenes/meshes/{star,lshape,star_hole_plate,u_block,icosphere5120}.ply")
