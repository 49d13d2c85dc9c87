"""The geometry-dependent rows of an :class:`.occluders.OccluderPlan`, made on the device from the
occluder meshes' current vertex buffers (docs/design.md §8.7).

The plan's topology (which faces an edge record joins, their orientations, the tree's structure
and which records each node holds) is made on the host once; everything that depends on where
the vertices are is made here with Dr.Jit operations in every frozen render (the integrator
calls :func:`refit` inside ``dr.freeze`` only; outside, the host remakes the plan when the
geometry changes): the faces' planes, the records'
ends and face planes (their packed rows), and a refit of every tree node's bounds (bounding
sphere, normal cone, the range of its faces' plane offsets, whether they are coplanar) by
scatter-reductions over the node's records. So a render inside ``dr.freeze`` follows moving
occluder meshes (the vertex buffers are the frozen function's inputs), and the occluder
derivatives (:mod:`.exact_shadow_grad`) work there too. The tree's split is the host's, made at
the first render: an occluder that moves far keeps a valid but looser tree.
"""
import drjit as dr
import mitsuba as mi

from .occluders import NO_FACE, REC_ROW


def _vertices(occ):
    """The occluder meshes' vertex buffers end to end (flat Float), as their ``first_vertex``."""
    V = dr.zeros(mi.Float, 3 * occ.n_vertices)
    for m in occ.meshes:
        buf = dr.detach(m["shape"].vertex_positions_buffer())
        dr.scatter(V, buf, dr.arange(mi.UInt32, 3 * m["vertices"]) + 3 * m["first_vertex"])
    return V


def _pack(cols, rows, width):
    """A packed row buffer (``rows`` x ``width`` floats) from its columns (None: zeros)."""
    out = dr.zeros(mi.Float, rows * width)
    idx = dr.arange(mi.UInt32, rows) * width
    for j, c in enumerate(cols):
        if c is not None:
            dr.scatter(out, c, idx + j)
    return out


def refit(occ):
    """dict(rec, node, fp, fn) for ``occ.device`` from the meshes' current vertices."""
    t = occ.device["refit"]
    with dr.suspend_grad():
        V = _vertices(occ)
        P = lambda i, on=True: dr.gather(mi.Point3f, V, i, on)
        nf = occ.n_faces
        fv = [dr.gather(mi.UInt32, t["fv"], 3 * dr.arange(mi.UInt32, nf) + k) for k in range(3)]
        p0, p1, p2 = (P(i) for i in fv)
        c = mi.Vector3f(dr.cross(p1 - p0, p2 - p0))
        ln = dr.norm(c)
        ok = t["fkept"] & (ln > 0)
        fn = dr.select(ok, c / dr.select(ok, ln, 1), 0)
        fd = dr.dot(fn, p0)
        # the records: face planes, ends
        R = dr.width(t["ra"])
        face = lambda f: (dr.gather(mi.Vector3f, fn, f, f != NO_FACE), dr.gather(mi.Float, fd, f, f != NO_FACE))
        (n1, d1), (n2, d2) = face(t["rf1"]), face(t["rf2"])
        A, B = P(t["ra"]), P(t["rb"])
        roc = [dr.gather(mi.Float, t["roc"], 4 * dr.arange(mi.UInt32, R) + k) for k in range(4)]
        rec = _pack([n1.x, n1.y, n1.z, d1, n2.x, n2.y, n2.z, d2, *roc, A.x, A.y, A.z, B.x, B.y, B.z,
                     None, None], R, REC_ROW)
        node = _refit_nodes(occ, t, A, B, n1, d1, n2, d2, t["rf1"] != NO_FACE, t["rf2"] != NO_FACE)
    return dict(rec=rec, node=node, fp=mi.Vector3f(p0), fn=fn)


def _refit_nodes(occ, t, A, B, n1, d1, n2, d2, has1, has2):
    """The packed node rows (:meth:`.occluders.OccluderPlan._packed_nodes`' layout) refitted to
    the records' current ends and faces: each node's bounds over the records it holds (pairs
    ``pn``, ``pr``: node, record)."""
    K = occ.n_nodes
    pn, pr = t["pn"], t["pr"]
    Ap, Bp = dr.gather(mi.Point3f, A, pr), dr.gather(mi.Point3f, B, pr)

    def reduce(op, value, init):
        out = dr.full(mi.Float, init, K)
        dr.scatter_reduce(op, out, value, pn)
        return out

    lo = [reduce(dr.ReduceOp.Min, dr.minimum(Ap[k], Bp[k]), 3e38) for k in range(3)]
    hi = [reduce(dr.ReduceOp.Max, dr.maximum(Ap[k], Bp[k]), -3e38) for k in range(3)]
    center = mi.Point3f(*[0.5 * (lo[k] + hi[k]) for k in range(3)])
    cp = dr.gather(mi.Point3f, center, pn)
    r = reduce(dr.ReduceOp.Max, dr.maximum(dr.norm(Ap - cp), dr.norm(Bp - cp)), 0.0)
    radius = r * (1 + 1e-5) + 1e-7
    # the normal cone: the mean of the faces' normals (a face counted once per record of it)
    h1, h2 = dr.gather(mi.Bool, has1, pr), dr.gather(mi.Bool, has2, pr)
    m1, m2 = dr.gather(mi.Vector3f, n1, pr, h1), dr.gather(mi.Vector3f, n2, pr, h2)
    nsum = dr.zeros(mi.Vector3f, K)
    dr.scatter_add(nsum, dr.select(h1, m1, 0) + dr.select(h2, m2, 0), pn)
    nfaces = dr.zeros(mi.Float, K)
    dr.scatter_add(nfaces, dr.select(h1, 1.0, 0.0) + dr.select(h2, 1.0, 0.0), pn)
    mean = nsum / dr.maximum(nfaces, 1)
    good = dr.norm(mean) >= 1e-6
    axis = dr.select(good, dr.normalize(mean), mi.Vector3f(0, 0, 1))
    ap = dr.gather(mi.Vector3f, axis, pn)
    big = 3e38
    dots = dr.minimum(dr.select(h1, dr.dot(ap, m1), big), dr.select(h2, dr.dot(ap, m2), big))
    cosc = dr.select(good, dr.clip(reduce(dr.ReduceOp.Min, dots, big), -1, 1), -1.0)
    # the faces' plane offsets from the centre, n_f . c - d_f, and their d range (flatness)
    p1d, p2d = dr.gather(mi.Float, d1, pr, h1), dr.gather(mi.Float, d2, pr, h2)
    e1, e2 = dr.dot(m1, cp) - p1d, dr.dot(m2, cp) - p2d
    e_lo = reduce(dr.ReduceOp.Min, dr.minimum(dr.select(h1, e1, big), dr.select(h2, e2, big)), big)
    e_hi = reduce(dr.ReduceOp.Max, dr.maximum(dr.select(h1, e1, -big), dr.select(h2, e2, -big)), -big)
    d_lo = reduce(dr.ReduceOp.Min, dr.minimum(dr.select(h1, p1d, big), dr.select(h2, p2d, big)), big)
    d_hi = reduce(dr.ReduceOp.Max, dr.maximum(dr.select(h1, p1d, -big), dr.select(h2, p2d, -big)), -big)
    dsum = dr.zeros(mi.Float, K)
    dr.scatter_add(dsum, dr.select(h1, p1d, 0) + dr.select(h2, p2d, 0), pn)
    e_lo = dr.select(nfaces > 0, e_lo, 0) - 1e-6 * radius
    e_hi = dr.select(nfaces > 0, e_hi, 0) + 1e-6 * radius
    # coplanar to float32 accuracy (the host's test is in float64)
    flat = (nfaces > 0) & (cosc >= 1 - 1e-6) & (
        d_hi - d_lo <= 1e-6 * dr.maximum(1, dr.maximum(dr.abs(d_lo), dr.abs(d_hi))))
    topo = [dr.gather(mi.Float, t["ntopo"], 4 * dr.arange(mi.UInt32, K) + k) for k in range(4)]
    flags = topo[0] + dr.select(flat, 2.0, 0.0)
    pln = dr.select(flat, axis, 0)
    pld = dr.select(flat, dsum / dr.maximum(nfaces, 1), 0)
    return _pack([center.x, center.y, center.z, radius, axis.x, axis.y, axis.z, cosc,
                  pln.x, pln.y, pln.z, pld, e_lo, e_hi, flags, topo[1], topo[2], topo[3], None, None],
                 K, 20)
