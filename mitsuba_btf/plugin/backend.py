"""The few operations the ``btf`` plugin's kernels need that differ between scalar and vector variants.

Kernels are written once with drjit; only reading a table at an index,
building a table from numpy, a loop's initial state and an opaque parameter
differ: scalar variants have no dynamic arrays, so they index the numpy copy.
Every such difference of the lookups and the image texels lives here.  One :class:`Backend` is made per variant, when
the plugin module is imported for it (:func:`mitsuba_btf.plugin.btf_class`),
and handed to the texel store and the lookups.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


class Backend:
    """Table reads and constructors for ``variant`` (the active Mitsuba variant).

    Attributes
    ----------
    variant : str
    scalar : bool
        Scalar variant: tables are numpy arrays and indices Python ints.
    mono : bool
        Monochrome variant (one colour channel).
    """

    def __init__(self, variant: str):
        self.variant = variant
        self.scalar = variant.startswith("scalar")
        self.mono = "mono" in variant
        self._ad = None if self.scalar else getattr(dr, "cuda" if variant.startswith("cuda") else "llvm").ad

    # -- tables -----------------------------------------------------------
    def array(self, a, dtype=np.float32):
        """A kernel-readable table of ``a`` (flattened by the caller): numpy in scalar variants."""
        a = np.ascontiguousarray(a)
        if self.scalar:
            return a
        if dtype in (np.int32, np.uint32):
            return mi.UInt32(a.astype(np.uint32))
        if dtype == np.float16:
            return self._ad.Float16(a)
        return mi.Float(a.astype(np.float32))

    # -- reads ------------------------------------------------------------
    def gather(self, table, idx):
        """``table[idx]`` as a Float."""
        if self.scalar:
            return float(table[int(idx)])
        return mi.Float(dr.gather(type(table), table, idx))

    def gather_index(self, table, idx):
        """``table[idx]`` of an index table, as a UInt32 (an int in scalar variants)."""
        if self.scalar:
            return int(table[int(idx)])
        return dr.gather(mi.UInt32, table, idx)

    def gather_vector(self, table, idx, n: int) -> tuple:
        """``table[idx·n : idx·n + n]`` as ``n`` Floats (floats in scalar variants).

        ``n`` scalar gathers, not one packet gather: drjit lowers a packet
        gather differently from one process to the next (about one process in
        eight traces another kernel), so every such process missed the kernel
        cache and compiled for seconds; scalar gathers trace the same kernel
        every time, at the same render speed.  A half-float table is widened.
        """
        if self.scalar:
            i = int(idx) * n
            return tuple(float(x) for x in table[i:i + n])
        if n == 1:
            return (self.gather(table, idx),)
        base = idx * n
        return tuple(mi.Float(dr.gather(type(table), table, base + d)) for d in range(n))

    def index(self, x):
        """A float- or int-valued index as an index (UInt32, or int in scalar variants)."""
        return int(x) if self.scalar else mi.UInt32(x)

    # -- kernel values ------------------------------------------------------
    def opaque(self, x: float):
        """``x`` as a kernel parameter that is not baked into the kernels (a float in scalar variants).

        Traversed parameters are opaque, so that changing them does not recompile.
        """
        return float(x) if self.scalar else dr.opaque(mi.Float, float(x))

    def loop_state(self, like, values) -> tuple:
        """The initial state of a :func:`drjit.while_loop` over the lanes of ``like``.

        Each value is broadcast to the lanes: an ``int`` as a UInt32, a
        ``float`` as a Float (plain values in scalar variants).
        """
        if self.scalar:
            return tuple(values)
        n = dr.width(like)
        return tuple(dr.full(mi.UInt32 if isinstance(v, int) else mi.Float, v, n) for v in values)
