"""Mitsuba plugins of the package, registered on import for the active variant.

- ``btf`` (BSDF): a stored BTF (:mod:`.btf_bsdf`);
- ``clamp`` (integrator): a nested integrator's samples, luminance-clamped
  against fireflies (:mod:`.clamp`).

Plugins are registered again after every :func:`mitsuba_btf.set_variant`.
Spectral variants are not supported (BTF images are RGB or gray).
"""

from __future__ import annotations

from ..runtime import register_plugin_hook

_classes: dict = {}


def variant_class(module, name: str):
    """Class ``name`` of plugin ``module`` for the active variant.

    A plugin class derives from its variant's Mitsuba base class and its
    kernels branch on the variant, so each variant gets its own copy of the
    module (the imported one for the variant it was imported under, a fresh
    execution of it for every other): no class sees another's globals.
    """
    import importlib.util

    import mitsuba as mi
    v = mi.variant()
    key = (module.__name__, name, v)
    if key not in _classes:
        mod = module
        if module.VARIANT != v:
            spec = importlib.util.find_spec(module.__name__)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        _classes[key] = getattr(mod, name)
    return _classes[key]


def btf_class():
    """The ``btf`` BSDF class of the active variant (:class:`.btf_bsdf.BTFBSDF`)."""
    from . import btf_bsdf
    return variant_class(btf_bsdf, "BTFBSDF")


def clamp_class():
    """The ``clamp`` integrator class of the active variant (:class:`.clamp.ClampIntegrator`)."""
    from . import clamp
    return variant_class(clamp, "ClampIntegrator")


def _register(variant: str) -> None:
    import mitsuba as mi
    if "spectral" in variant or "polarized" in variant:
        return
    bsdf, integrator = btf_class(), clamp_class()
    mi.register_bsdf("btf", lambda props: bsdf(props))
    mi.register_integrator("clamp", lambda props: integrator(props))


register_plugin_hook(_register)
