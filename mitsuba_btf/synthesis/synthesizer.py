"""One configuration's images (:class:`Synthesizer`) and the task factory of a synthesis (:class:`SynthesisJob`).

A :class:`Synthesizer` is built once per process from a
:class:`~.config.SynthesisConfig`: its template renderer and caches (warped
references with their search trees, the samples' relighting templates) hold
only pure functions of their keys, so an image never depends on what ran
before it in the process (:mod:`.driver`).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..io.samples import SampleSet, load_sample_set
from .blend import ImageResult, detect_regular_grid, quadrilinear_choices, synthesize_image
from .blockcopy import BlockCopyParams, ReferenceIndex, chromaticity
from .gloss import lobe_bsdf
from .coherent import coherent_image, relight_confidence, relight_ratio
from .reference import ReferenceChoice, choose_references, warp_reference
from .layout import choose_relief, layout_blend
from .template import TemplateRenderer, sink_outside, template_seed

from .config import REGISTERED_SPATIAL_WEIGHT, SynthesisConfig
from .gains import calibrated_gain, relight_gain

__all__ = ["Synthesizer", "SynthesisJob", "LEVEL_SAMPLES"]

#: Samples whose ``T_s / I_s`` give the templates' level for ``calibration_level="median"``.
LEVEL_SAMPLES = 24


class Synthesizer:
    """Synthesize the images of one configuration (one per process).

    Parameters
    ----------
    cfg : SynthesisConfig
    samples : SampleSet, optional
        Already loaded set (else loaded from ``cfg.samples``).
    """

    def __init__(self, cfg: SynthesisConfig, samples: SampleSet | None = None):
        self.cfg = cfg
        self.samples = samples if samples is not None else load_sample_set(cfg.samples)
        self.mask = self.samples.mask()
        self._valid = None
        self.templates = None  # options are checked by SynthesisConfig itself
        if cfg.method == "blockcopy" or cfg.relight:
            relief = 1.0 if not cfg.layout or cfg.template_relief == "auto" else float(cfg.template_relief)
            self.templates = self.template_renderer(relief)
        self.grid = detect_regular_grid(self.samples.settings) if cfg.interpolation == "quadrilinear" else None
        if cfg.interpolation == "quadrilinear" and self.grid is None:
            raise InputError(self.samples.root / "samples.json",
                             "quadrilinear interpolation needs samples on a full regular grid")
        self._cache: OrderedDict = OrderedDict()
        #: The albedo's chromaticity: the colour the block copy matches (``block.colour_weight``).
        self.target_chroma = None
        self._sample_means: dict = {}
        if cfg.block.colour_weight > 0:
            a = None if cfg.albedo is None else np.asarray(cfg.albedo, np.float32)
            if a is None or a.ndim != 3 or a.shape[2] != 3 or self.samples.image(0).ndim != 3:
                raise InputError(None, "colour matching (colour_weight) needs an RGB albedo and RGB samples")
            self.target_chroma = chromaticity(a)
        self._tpl_cache: dict = {}
        self._brightness: dict = {}
        self._level: float | None = None

    def template_renderer(self, relief: float = 1.0) -> TemplateRenderer:
        """The templates' renderer, of :meth:`template_height` times ``relief`` (the layout rule's height scale)."""
        cfg = self.cfg
        maxt = float(np.max(cfg.settings[:, [0, 2]])) if len(cfg.settings) else 81.0
        if cfg.relight:  # the samples' own settings are rendered too (relighting templates)
            maxt = max(maxt, float(np.max(self.samples.settings[:, [0, 2]])))
        lobe = cfg.template_lobe
        h = self.template_height()
        return TemplateRenderer(h if relief == 1 else h * np.float32(relief), cfg.albedo, cfg.template_albedo,
                                cfg.template_spp, max_theta_deg=max(maxt, 1.0),
                                bsdf=None if lobe is None else lobe_bsdf(lobe),
                                albedo_key="reflectance" if lobe is None else "diffuse_reflectance",
                                albedo_scale=1.0 if lobe is None else lobe["diffuse_scale"],
                                # A patch of non-periodic photos has no known surroundings.
                                extend="lowest" if cfg.layout and not cfg.periodic else "wrap",
                                normals=cfg.template_normals)

    def choose_relief(self) -> tuple[float, dict]:
        """:func:`.layout.choose_relief` for this configuration: the relief scale, and each candidate's error."""
        seed = template_seed(self.cfg.seed, 0, stream=0x5A)

        def render(scale, indices):
            # The renderer built for an unresolved "auto" is the relief at scale 1.
            r = self.templates if scale == 1 and self.templates is not None else self.template_renderer(scale)
            return [r.render(self.samples.settings[k], seed=seed) for k in indices]

        return choose_relief(render, self.surface_image, self.samples.settings, self.cfg.coords, self.valid_texels(),
                             self.cfg.refs, self.cfg.beta, self.cfg.gamma)

    def valid_texels(self) -> np.ndarray | None:
        """Under the layout rule, the texels whose sample pixel is in the samples' mask (None: no mask)."""
        if not self.cfg.layout or self.mask is None:
            return None
        if self._valid is None:  # every image of the layout rule needs it
            c = np.rint(self.cfg.coords).astype(np.int64)
            H, W = self.mask.shape
            self._valid = self.mask[np.clip(c[..., 0], 0, H - 1), np.clip(c[..., 1], 0, W - 1)]
        return self._valid

    def template_height(self) -> np.ndarray:
        """The height field the templates render: ``cfg.height``, sunk outside the mask under the layout rule.

        Under the layout rule every output texel has a sample pixel, and where
        that pixel is outside the samples' mask the texel is no surface
        (:func:`.template.sink_outside`).
        """
        valid = self.valid_texels()
        return self.cfg.height if valid is None else sink_outside(self.cfg.height, valid)

    def choices(self, i: int) -> list[ReferenceChoice]:
        """References of target ``i`` with their weights."""
        t = self.cfg.settings[i]
        if self.grid is not None:
            return quadrilinear_choices(t, self.samples.settings, self.grid)
        # The layout rule reads every reference at the texel's own sample point, so its
        # references are the samples nearest in direction, unrotated.
        return choose_references(t, self.samples.settings, self.cfg.refs, self.cfg.beta, self.cfg.gamma,
                                 self.cfg.isotropic, directions=self.cfg.layout)

    def anchored(self, choice: ReferenceChoice) -> bool:
        """Whether block copy from ``choice`` is pulled toward the coordinate map (``coherence``).

        The map gives sample-image pixels, so only an unrotated reference in
        the surface plane (the sample image itself) shares its positions.
        """
        return (self.cfg.method == "blockcopy" and self.cfg.coords is not None and self.cfg.coherence > 0
                and choice.identity and self.samples.rectified)

    def _params_for(self, choice: ReferenceChoice, ref_shape) -> BlockCopyParams:
        if self.anchored(choice):
            return replace(self.cfg.block, spatial_weight=float(self.cfg.coherence))
        # The registered spatial term needs a position correspondence: an
        # unwarped reference on the height field's own grid.
        reg = (self.cfg.registered and choice.identity and self.samples.rectified
               and tuple(ref_shape) == tuple(self.cfg.height.shape))
        return replace(self.cfg.block, spatial_weight=REGISTERED_SPATIAL_WEIGHT if reg else 0.0)

    def reference(self, choice: ReferenceChoice, target) -> ReferenceIndex:
        """The warped, indexed reference of ``choice`` for ``target`` (cached)."""
        about = round(float(target[3]), 9) if choice.reflected else None
        light = round(float(target[2]), 9) if self.cfg.irradiance else None
        key = (choice.index, round(choice.rotation_deg, 9), choice.reflected, about, light)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        s = self.samples
        w = warp_reference(s.image(choice.index), s.settings[choice.index], target, choice,
                           rectified=s.rectified, periodic=self.cfg.periodic,
                           valid=self.mask if s.rectified else None, resample=self.cfg.resample,
                           irradiance=self.cfg.irradiance)
        ri = ReferenceIndex(w.image, w.valid, self._params_for(choice, w.image.shape[:2]),
                            periodic=self.cfg.periodic and s.rectified)
        self._cache[key] = ri
        while len(self._cache) > max(1, self.cfg.cache_size):
            self._cache.popitem(last=False)
        return ri

    def surface_image(self, index: int) -> np.ndarray:
        """Sample ``index`` in the surface plane, unrotated (cached; the coherent method's reference)."""
        key = ("surface", int(index))
        if key not in self._cache:
            s = self.samples
            ident = ReferenceChoice(int(index), 1.0, 0.0)
            self._cache[key] = warp_reference(s.image(index), s.settings[index], s.settings[index], ident,
                                              rectified=s.rectified, irradiance=False).image
            while len(self._cache) > max(1, self.cfg.cache_size):
                self._cache.popitem(last=False)
        self._cache.move_to_end(key)
        return self._cache[key]

    def relight_template(self, setting) -> np.ndarray:
        """Template of the height field at ``setting`` for coherent relighting.

        All relighting templates share one sampler seed: their noise is
        correlated, so it largely cancels in the ratios (and the BTF stays
        close to low rank).
        """
        return self.templates.render(setting, seed=template_seed(self.cfg.seed, 0, stream=0x5A))

    def sample_template(self, index: int) -> np.ndarray:
        """:meth:`relight_template` at sample ``index``'s setting (cached)."""
        if index not in self._tpl_cache:
            self._tpl_cache[index] = self.relight_template(self.samples.settings[index])
        return self._tpl_cache[index]

    def sample_brightness(self, index: int) -> float:
        """Mean of :meth:`sample_template` (cached; only this is kept for the block copy's gains)."""
        if index not in self._brightness:
            tpl = self._tpl_cache.get(index)
            self._brightness[index] = float(np.mean(tpl if tpl is not None else
                                                    self.relight_template(self.samples.settings[index])))
        return self._brightness[index]

    def sample_mean(self, index: int) -> float:
        """Mean gray value of sample ``index`` over its valid pixels (cached; :func:`calibrated_gain`)."""
        if index not in self._sample_means:
            from ..io.images import to_gray
            g = to_gray(np.asarray(self.samples.image(index), np.float32))
            self._sample_means[index] = float(np.mean(g if self.mask is None else g[self.mask]))
        return self._sample_means[index]

    def template_level(self) -> float:
        """What :func:`calibrated_gain` compares ``T_s / I_s`` with (``calibration_level``; cached).

        ``"median"``: the median of ``T_s / I_s`` over :data:`LEVEL_SAMPLES` samples spread
        evenly through the sample list (every worker picks the same ones and renders them with
        the same seeds, so all agree).  ``"absolute"``: 1.
        """
        if self._level is None:
            self._level = 1.0
            if self.cfg.calibration_level == "median":
                n = len(self.samples.settings)
                idx = np.unique(np.rint(np.linspace(0, n - 1, min(n, LEVEL_SAMPLES))).astype(int))
                r = [self.sample_brightness(int(i)) / self.sample_mean(int(i)) for i in idx
                     if self.sample_mean(int(i)) > 1e-12]
                self._level = float(np.median(r)) if r else 1.0
        return self._level

    def template(self, i: int) -> np.ndarray:
        """Gray template of target ``i``."""
        return self.templates.render(self.cfg.settings[i], seed=template_seed(self.cfg.seed, i))

    def image(self, i: int, trace: bool = False) -> tuple[ImageResult, np.ndarray, list]:
        """Synthesize target ``i``: ``(result, template, choices)``."""
        t = self.cfg.settings[i]
        ch = self.choices(i)
        if self.cfg.method == "coherent":
            w = np.array([c.weight for c in ch])
            scale = w
            if self.cfg.irradiance:  # the cos θ_lT / cos θ_lS of warp_reference, folded into the weights
                scale = w * np.cos(np.radians(t[2])) / np.cos(np.radians(self.samples.settings[[c.index for c in ch], 2]))
            ratios = conf = None
            tpl = None
            if self.cfg.relight:
                tpl = self.relight_template(t)
                stpl = [self.sample_template(c.index) for c in ch]
                ratios = [relight_ratio(tpl, st) for st in stpl]
                conf = [relight_confidence(st) for st in stpl] if len(ch) > 1 else None
            img = coherent_image([self.surface_image(c.index) for c in ch], scale, self.cfg.coords, ratios, conf)
            return ImageResult(image=img, weights=w), tpl, ch
        if self.cfg.layout:
            img, tpl = self.layout_image(t, ch)
            return ImageResult(image=img, weights=np.array([c.weight for c in ch])), tpl, ch
        tpl = self.template(i)
        refs = [self.reference(c, t) for c in ch]
        gains = levels = None
        if self.cfg.relight:
            level, lim = self.template_level(), self.cfg.gain_max
            gains = [calibrated_gain(relight_gain(tpl, self.sample_brightness(c.index), lim),
                                     self.sample_brightness(c.index) / level, self.sample_mean(c.index),
                                     self.cfg.calibration, lim) for c in ch]
            if self.cfg.part_level == "sample":
                levels = [self.sample_mean(c.index) * g for c, g in zip(ch, gains)]
            if self.cfg.irradiance:  # warp_reference already scaled by cos θ_lT / cos θ_lS
                gains = [g * np.cos(np.radians(self.samples.settings[c.index, 2])) / np.cos(np.radians(t[2]))
                         for g, c in zip(gains, ch)]
        anchors = [self.cfg.coords if self.anchored(c) else None for c in ch]
        res = synthesize_image(tpl, refs, [c.weight for c in ch], seed=[self.cfg.seed, i], trace=trace, gains=gains,
                               anchors=anchors, chroma=self.target_chroma, levels=levels)
        return res, tpl, ch

    def layout_image(self, target, choices: list[ReferenceChoice]) -> tuple[np.ndarray, np.ndarray]:
        """The layout rule: each reference read where the layout says: ``(image, target template)``.

        The output texel ``p`` shows sample point ``coords[p]`` in every
        sample, so reference ``m`` gives ``sample_m[coords[p]] · T_T[p] /
        T_m[p]`` (:func:`.coherent.relit_gather`): the measured pixel, moved
        from its light and view to the target's by the templates' shading
        ratio, cast shadows included.  Where the template ``T_m`` shows that
        sample ``m`` did not see ``p`` lit, its pixel holds little of the lit
        appearance: the references are blended with their Eq. 8 weights
        times each pixel's confidence (:func:`.coherent.relight_confidence`),
        so a pixel leans on the references that saw it lit.  A block matched
        elsewhere is never better there: on real photos, block-copied pixels
        where every reference was dark predicted the held-out photos worse
        than the floored ratio (``scripts/eval_photos.py``).
        """
        tpl = self.relight_template(target)
        img = layout_blend([self.surface_image(c.index) for c in choices], [c.weight for c in choices],
                           self.cfg.coords, tpl, [self.sample_template(c.index) for c in choices], self.valid_texels())
        return img, tpl


# ----------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class SynthesisJob:
    """The task factory of a synthesis (:meth:`mitsuba_btf.execution.Executor.map`).

    Called once per worker process: builds the :class:`Synthesizer` (from
    ``samples``, or from ``cfg.samples``' folder when None) and returns the
    function that synthesizes one setting's image by index.
    """

    cfg: SynthesisConfig
    samples: SampleSet | None = None

    def __call__(self):
        syn = Synthesizer(self.cfg, self.samples)
        return lambda i: syn.image(i)[0].image
