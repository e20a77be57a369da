"""Mitsuba plugins of the package: the ``btf`` BSDF (registered on import for the active variant).

Plugins are registered again after every :func:`mitsuba_btf.set_variant`.
Spectral variants are not supported (BTF images are RGB or gray).
"""

from __future__ import annotations

from ..runtime import register_plugin_hook

_classes: dict = {}


def btf_class():
    """The ``btf`` BSDF class of the active variant."""
    import mitsuba as mi
    v = mi.variant()
    if v not in _classes:
        from .btf_bsdf import make_btf_class
        _classes[v] = make_btf_class()
    return _classes[v]


def _register(variant: str) -> None:
    import mitsuba as mi
    if "spectral" in variant or "polarized" in variant:
        return
    cls = btf_class()
    mi.register_bsdf("btf", lambda props: cls(props))


register_plugin_hook(_register)
