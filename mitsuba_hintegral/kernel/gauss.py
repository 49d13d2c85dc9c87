"""Gauss-Legendre node tables (from ``numpy.polynomial.legendre.leggauss``) as Dr.Jit arrays.

Two layouts are stored in one flat table so a kernel can gather the nodes of any order per lane:

* general order M: nodes t_i in (0, 1) and weights w_i with sum w_i = 1, so
  ``int_a^{a+h} g ~= h * sum_i w_i g(a + h t_i)``;
* symmetric order M: the M positive nodes of the 2M-point rule on [-1, 1] with their weights, so
  for an even integrand ``int_0^h g ~= h * sum_i w_i g(h t_i)`` (2M-point accuracy at M evaluations).

``pairs`` holds the same tables interleaved (node, weight), and ``node_weight`` reads one entry
per lane with one gather: in Float32 of a 64-bit word holding both (``words``), in Float64 a
packet gather of the 2-vector. Order M of a layout starts at ``offset(M) = M (M - 1) / 2`` (plus
``MMAX (MMAX + 1) / 2`` for the symmetric layout).
"""
from functools import lru_cache

import numpy as np

from ._jit import array2_t

MMAX = 32


@lru_cache(maxsize=None)
def rule(M, symmetric=False):
    """Nodes and weights (float64 numpy) of one rule in the layout described above."""
    if symmetric:
        x, w = np.polynomial.legendre.leggauss(2 * M)
        keep = x > 0
        return x[keep], w[keep]
    x, w = np.polynomial.legendre.leggauss(M)
    return (x + 1) / 2, w / 2


@lru_cache(maxsize=None)
def _flat():
    nodes, weights = [], []
    for symmetric in (False, True):
        for M in range(1, MMAX + 1):
            t, w = rule(M, symmetric)
            nodes.append(t)
            weights.append(w)
    return np.concatenate(nodes), np.concatenate(weights)


SYMMETRIC_BASE = MMAX * (MMAX + 1) // 2
#: Float32 node reads by one 64-bit gather (``node_weight``); read when a kernel is traced, False
#: gives the 2-vector packet gather of before (benchmarks/kernel_variants.py times both)
WORD_GATHER = True

_tables = {}


def tables(T):
    """(nodes, weights) as arrays of float type ``T`` (cached per type)."""
    key = T
    if key not in _tables:
        t, w = _flat()
        _tables[key] = (T(t), T(w))
    return _tables[key]


_pairs = {}


def pairs(T):
    """(node, weight) interleaved in one array of float type ``T``: entry j of the flat table is at
    2j, 2j + 1, so one packet gather of a 2-vector fetches both (cached per type)."""
    if T not in _pairs:
        t, w = _flat()
        _pairs[T] = T(np.stack([t, w], axis=1).ravel())
    return _pairs[T]


_words = {}


def words(T):
    """Entry j of the flat table as one unsigned 64-bit word of the JIT flavour of ``T``: the
    float32 node's bits in the low half, the float32 weight's in the high half (cached per type;
    read by :func:`node_weight` in Float32 only)."""
    if T not in _words:
        import drjit as dr
        t, w = _flat()
        pair = np.stack([t, w], axis=1).astype(np.float32)
        _words[T] = dr.uint64_array_t(T)(pair.view("<u8").ravel())
    return _words[T]


def node_weight(T, index, active=True):
    """(node, weight) of the flat table's entries ``index`` (an unsigned JIT array), one gather;
    lanes outside the mask ``active`` read nothing and get (0, 0).

    Float32: one gather of a 64-bit word split into two floats. Dr.Jit's LLVM backend compiles
    the packet gather of a 2-vector (what Float64 uses) into one scalar load per lane and a
    transpose; the 64-bit gather is a vector gather: the Float32 kernel on mix (b) takes
    0.79-0.88x the time (docs/design.md §2.10, "Node reads")."""
    import drjit as dr
    if WORD_GATHER and dr.type_v(T) == dr.VarType.Float32:
        u = dr.gather(dr.uint64_array_t(T), words(T), index, active)
        U32 = dr.uint32_array_t(T)
        return dr.reinterpret_array(T, U32(u & 0xFFFFFFFF)), dr.reinterpret_array(T, U32(u >> 32))
    return dr.gather(array2_t(T), pairs(T), index, active)


def offset(M, symmetric):
    """Index of the first node of order ``M`` (an unsigned JIT array) in the flat table."""
    base = M * (M - 1) // 2
    if symmetric is True:
        return base + SYMMETRIC_BASE
    if symmetric is False:
        return base
    import drjit as dr
    return dr.select(symmetric, base + SYMMETRIC_BASE, base)
