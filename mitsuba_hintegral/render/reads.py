"""The edge loop's reads of the edge buffer (:func:`.edge_topology.gather`): one edge's
(oa, ob, last) (:func:`_edge_reads`) and a light group's data at its first edge
(:class:`GroupReads`, :func:`_group_reads`), by packet gathers of the packed buffers in primal
renders (docs/design.md §4.4.2) or one gather per array. Uses :mod:`.edge_topology` (the row
lengths) and :mod:`.jit`.
"""
from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from . import edge_topology
from .jit import _packets

def _edge_reads(edges, i, packed):
    """(oa, ob, last) of edge ``i``: two packet gathers of ``edges["edge_pack"]`` where ``packed``
    (primal renders: the pack is detached), else three gathers of the differentiable arrays."""
    if not packed:
        return (dr.gather(mi.Vector3f, edges["oa"], i), dr.gather(mi.Vector3f, edges["ob"], i),
                dr.gather(mi.Bool, edges["last"], i))
    u, v = _packets(edges["edge_pack"], i, edge_topology.EDGE_ROW)
    return mi.Vector3f(u[0], u[1], u[2]), mi.Vector3f(v[0], v[1], v[2]), u[3] != 0


class GroupReads(NamedTuple):
    """A light group's data read at its first edge (:func:`_group_reads`)."""
    center: object
    center_lo: object
    radius: object
    fan: object
    normal: object
    next: object                          # the next group's first edge
    last_oa: object                       # oa of the group's last edge (the culling test's)


def _group_reads(edges, i, packed=False):
    """The :class:`GroupReads` at edge ``i`` (detached): four packet gathers of
    ``edges["group_pack"]`` where ``packed``, else one gather per array (the same values)."""
    if not packed:
        nxt = dr.gather(mi.UInt32, edges["next"], i)
        return GroupReads(dr.gather(mi.Vector3f, edges["center"], i),
                dr.gather(mi.Vector3f, edges["center_lo"], i),
                dr.gather(mi.Float, edges["radius"], i), dr.gather(mi.Float, edges["fan"], i),
                dr.gather(mi.Vector3f, edges["normal"], i), nxt,
                dr.gather(mi.Vector3f, edges["oa_detached"], nxt - 1))
    r = _packets(edges["group_pack"], i, edge_topology.GROUP_ROW)
    v = lambda a: mi.Vector3f(a[0], a[1], a[2])
    return GroupReads(v(r[0]), v(r[1]), r[0][3], r[1][3], v(r[2]),
                      dr.reinterpret_array(mi.UInt32, r[2][3]), v(r[3]))
