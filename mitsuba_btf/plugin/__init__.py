"""Mitsuba plugins of the package: the ``btf`` BSDF (registered on import for the active variant).

Plugins are registered again after every :func:`mitsuba_btf.set_variant`.
Spectral variants are not supported (BTF images are RGB or gray).
"""

from __future__ import annotations

from ..runtime import register_plugin_hook

_classes: dict = {}


def btf_class():
    """The ``btf`` BSDF class of the active variant (:class:`.btf_bsdf.BTFBSDF`).

    A plugin class derives from its variant's ``mi.BSDF`` and its kernels
    branch on the variant, so each variant gets its own copy of the module
    (the imported one for the variant it was imported under, a fresh
    execution of it for every other): no class sees another's globals.
    """
    import importlib.util

    import mitsuba as mi
    v = mi.variant()
    if v not in _classes:
        from . import btf_bsdf
        mod = btf_bsdf
        if btf_bsdf.VARIANT != v:
            spec = importlib.util.find_spec(btf_bsdf.__name__)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        _classes[v] = mod.BTFBSDF
    return _classes[v]


def _register(variant: str) -> None:
    import mitsuba as mi
    if "spectral" in variant or "polarized" in variant:
        return
    cls = btf_class()
    mi.register_bsdf("btf", lambda props: cls(props))


register_plugin_hook(_register)
