"""Template images (paper Sec. 6.1): gray Mitsuba renderings of the height field.

The template carries the geometry's shadows, occlusions, interreflections
and shading at the target setting; the block copy uses it only as a guide,
so minor errors in the height field are tolerated (the paper's remark).
Templates are rendered through :class:`mitsuba_btf.render.HeightFieldRenderer`
(one compiled kernel for all settings) with a Lambertian BSDF and either a
constant albedo or the luminance of a given (recovered or synthesized) one,
or with that albedo under a specular lobe fitted to the samples (:mod:`.gloss`).
"""

from __future__ import annotations

import numpy as np

from ..io.images import to_gray

__all__ = ["TemplateRenderer", "template_seed", "sink_outside"]

#: Albedo of a constant-albedo template; any value works (templates are equalized).
CONSTANT_ALBEDO = 0.5


def template_seed(seed: int, index: int, stream: int = 0x7E) -> int:
    """Sampler seed of the template of setting ``index``: a function of ``(seed, index, stream)`` only.

    ``stream`` separates kinds of templates: the block copy's per-target
    templates use the default; the coherent method's relighting templates
    use their own stream (and share one seed on purpose).
    """
    return int(np.random.SeedSequence([int(seed), int(index), int(stream)]).generate_state(1)[0])


def sink_outside(height: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """The height field the templates render where only ``valid`` pixels are material, ``(H, W)`` float32.

    A pixel outside a sample set's mask is no surface (background, or the
    far side of an object's silhouette, a depth edge), and whatever height
    a recovery gave it must cast no shadow onto the material: it is lowered
    to the lowest valid height, so the material's own relief alone shades
    and shadows it.  Without a mask (or with no pixel outside it) the
    height is returned as it is.
    """
    h = np.array(height, dtype=np.float32)
    if valid is None:
        return h
    v = np.asarray(valid, dtype=bool)
    if v.shape != h.shape:
        raise ValueError(f"valid {v.shape} and height {h.shape} differ in size")
    if v.any() and not v.all():
        h[~v] = h[v].min()
    return h


class TemplateRenderer:
    """Render gray templates of one height field.

    Parameters
    ----------
    height : ndarray ``(H, W)``
        Heights, pixel-spacing units (:mod:`mitsuba_btf.surface`).
    albedo : ndarray ``(H, W)`` or ``(H, W, 3)``, optional
        Used (as its luminance) when ``use_albedo``.
    use_albedo : bool
        Recovered/synthesized albedo in the template instead of a constant.
    spp : int
        Samples per pixel.
    indirect_every : int
        Every n-th sample of a pixel carries the interreflection (weighted by
        n).  A template's noise is mostly its interreflection's: with the
        default 2 and the synthesis' 4 spp it is within about 10 % of the
        noise of 8 spp with 4, in about two thirds of the time
        (``scripts/bench_btf.py --only image``).
    max_theta_deg : float
        Largest view/light polar angle the periodic border must cover.
    bsdf : dict, optional
        Mitsuba BSDF dict (default ``diffuse``); its ``albedo_key`` gets the albedo.
    albedo_key : str
        BSDF parameter of the albedo texture (``diffuse_reflectance`` for a
        :func:`.gloss.lobe_bsdf` lobe).
    albedo_scale : float
        Factor of the albedo in the texture (a fitted lobe's ``diffuse_scale``).
    extend : ``"wrap"`` | ``"lowest"``
        How the height field continues past its border: periodically (a
        tileable field) or by a floor that casts no shadow (a patch of a photo).
    normals : ndarray ``(H, W, 3)``, optional
        Shading normals in place of the height field's own (a recovery's).
    """

    def __init__(self, height: np.ndarray, albedo: np.ndarray | None = None, use_albedo: bool = False,
                 spp: int = 16, max_theta_deg: float = 81.0, bsdf: dict | None = None,
                 indirect_every: int = 2,
                 albedo_key: str = "reflectance", albedo_scale: float = 1.0, extend: str = "wrap",
                 normals: np.ndarray | None = None):
        from ..render import HeightFieldRenderer
        h = np.asarray(height, dtype=np.float32)
        if use_albedo and albedo is None:
            raise ValueError("use_albedo needs an albedo map")
        a = to_gray(np.asarray(albedo, np.float32)) if use_albedo else np.full(h.shape, CONSTANT_ALBEDO, np.float32)
        if a.shape != h.shape:
            raise ValueError(f"albedo {a.shape} and height {h.shape} differ in size")
        self.shape = h.shape
        self.spp = int(spp)
        self.use_albedo = bool(use_albedo)
        self.renderer = HeightFieldRenderer(h, albedo=np.clip(a * float(albedo_scale), 0.0, 1.0),
                                            bsdf=bsdf or {"type": "diffuse"}, albedo_key=albedo_key,
                                            spp=self.spp, max_theta_deg=max_theta_deg, extend=extend,
                                            indirect_every=indirect_every,
                                            normals=normals)

    def render(self, setting, seed: int = 0) -> np.ndarray:
        """Gray template ``(H, W)`` float32 at ``setting`` (degrees), surface plane."""
        return self.renderer.render(setting, plane="surface", channels="gray", seed=seed)
