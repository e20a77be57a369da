"""The few operations the ``btf`` plugin's kernels need that differ between scalar and vector variants.

Kernels are written once with drjit; only reading a table at an index and
building a table from numpy differ: scalar variants have no dynamic arrays,
so they index the numpy copy.  One :class:`Backend` is made per variant, when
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

    def packet_type(self, name: str):
        """A drjit packet type of the variant's backend (``"Array3f16"``, ``"Array4f16"``, ``"Array4f"``)."""
        return getattr(self._ad, name)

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

    def index(self, x):
        """A float-valued index as an index (UInt32, or int in scalar variants)."""
        return int(x) if self.scalar else mi.UInt32(x)
