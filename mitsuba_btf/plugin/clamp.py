"""The ``clamp`` integrator plugin (:class:`ClampIntegrator`): a nested integrator's samples, clamped.

A path tracer finds light that reaches a diffuse surface through a specular
one (a glass sphere's caustic, a mirror's reflection of a light) only when a
BSDF-sampled path happens to hit the emitter: rare samples of large value,
the isolated bright pixels (*fireflies*) that a denoiser keeps as features.
Clamping each camera sample's luminance removes them at the price of a bias
that lowers only what the clamp cuts.  Like :mod:`.btf_bsdf` this module is
imported once per variant (:func:`mitsuba_btf.plugin.variant_class`).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: The variant this module was imported for.
VARIANT = mi.variant()


class ClampIntegrator(mi.SamplingIntegrator):
    """The ``clamp`` integrator: the nested integrator's radiance per camera sample, luminance-clamped.

    .. list-table::
       :header-rows: 1

       * - Parameter
         - Type
         - Description
         - Default
       * - (nested)
         - integrator
         - The sampling integrator whose samples are clamped (e.g. ``path``).
         - (required)
       * - ``max_value``
         - float
         - Largest luminance one camera sample may carry (scene radiance units);
           a brighter sample is scaled down to it, its colour kept.
         - 10.0

    Example::

        <integrator type="clamp">
            <float name="max_value" value="4"/>
            <integrator type="path"><integer name="max_depth" value="5"/></integrator>
        </integrator>
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        nested = [props[k] for k in props.keys() if isinstance(props[k], mi.SamplingIntegrator)]
        if len(nested) != 1:
            raise ValueError(f"clamp: needs exactly one nested sampling integrator, got {len(nested)}")
        self.nested = nested[0]
        self.max_value = float(props.get("max_value", 10.0))
        if not self.max_value > 0:
            raise ValueError(f"clamp: max_value must be > 0, got {self.max_value}")

    def sample(self, scene, sampler, ray, medium=None, active=True):
        L, valid, aovs = self.nested.sample(scene, sampler, ray, medium, active)
        lum = mi.luminance(L)
        # Opaque: a new clamp value changes a value, not the kernel.
        top = dr.opaque(mi.Float, self.max_value) if dr.is_jit_v(mi.Float) else self.max_value
        scale = dr.select(lum > top, top / dr.maximum(lum, 1e-12), 1.0)
        return L * scale, valid, aovs

    def aov_names(self):
        return self.nested.aov_names()

    def to_string(self):
        return f"ClampIntegrator[max_value={self.max_value}, nested={self.nested}]"
