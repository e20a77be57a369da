"""The BTF synthesis driver: every target setting of a list, one image each, into a BTF file.

Per target setting ``C_T`` (index ``i``):

1. template: gray rendering of the height field at ``C_T`` (:mod:`.template`);
2. references: the ``M`` nearest samples by Eq. 6/7 with Eq. 8 weights, or
   quadrilinear weights on a regular sample grid, each warped to ``C_T``
   (:mod:`.reference`);
3. one block copy per reference (:mod:`.blockcopy`), averaged (:mod:`.blend`);
4. the image is written to the BTF (:class:`mitsuba_btf.io.btf.BTF`), atomically.

Reproducibility and resuming
----------------------------
Every random choice of image ``i`` is seeded from ``(seed, i)`` only (the
template's sampler seed, the block copy's tie-breaking), and the caches
(warped references and their search trees) only ever hold pure functions of
their keys, so an image never depends on what ran before it in the process,
on the number of workers or on the order of completion.  A run killed at any
point (even ``kill -9``) and resumed with ``resume=True`` therefore produces
the same bytes as an uninterrupted one; unfinished, truncated or corrupt
images are found by the BTF's checksum log and redone.

Parallelism
-----------
One setting is one task of :class:`mitsuba_btf.execution.Executor`:
``workers > 1`` local processes (``spawn``), or the workers of a Dask
cluster (``scheduler``), each with its own :class:`Synthesizer` (Mitsuba
template renderer and caches) built once.  They return images and the caller
alone writes them, so the BTF's index stays the one record of what is done,
and a killed caller leaves no writer behind (local workers also exit when
their parent disappears).
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError, describe_differences
from ..execution import Executor, progress_bar
from ..io.atomic import check_output, exclusive_writer
from ..io.btf import BTF
from ..io.images import read_image
from ..io.samples import SampleSet, load_sample_set
from ..surface import load_albedo, load_height
from .blend import ImageResult, detect_regular_grid, quadrilinear_choices, synthesize_image
from .blockcopy import BlockCopyParams, ReferenceIndex, chromaticity
from .gloss import GlossLobe, fit_gloss_to_recovery, lobe_bsdf
from .coherent import (RATIO_MAX, check_coords, coherent_image, exemplar_to_sample_coords, relight_confidence,
                       relight_ratio)
from .reference import ReferenceChoice, choose_references, warp_reference
from .template import TemplateRenderer, template_seed

__all__ = ["SynthesisConfig", "Synthesizer", "synthesize_btf", "REGISTERED_SPATIAL_WEIGHT", "DEFAULT_COLOUR_WEIGHT",
           "DEFAULT_CALIBRATION", "DEFAULT_REFS", "calibrated_gain", "relight_gain", "load_height"]

#: λ of the spatial term used with ``registered=True`` (see :class:`BlockCopyParams`):
#: a 3-pixel displacement costs about as much as a typical good match (normalized SSD ~0.01).
REGISTERED_SPATIAL_WEIGHT = 0.03

#: λ_c of the colour term when an RGB albedo is given and ``block`` does not set it: the copies
#: of a texel then come from sample points of its colour at every setting, so scenes that blend
#: settings keep the colours (``scripts/eval_scene.py``: pebbles +1.6 to +3.2 dB over gray matching).
DEFAULT_COLOUR_WEIGHT = 1.0

#: κ of :func:`calibrated_gain` in ``synthesize_btf``: how far each copy's brightness moves from its
#: sample's toward the template's.  Chosen on the tuning materials (``scripts/eval_scene.py``, PSNR dB,
#: cylinder / sphere / plane): κ 0 → 1 → 0.75 gives pebbles 33.9/36.2/37.7 → 35.6/37.9/38.7 →
#: 35.5/37.8/38.8, plaster 30.3/32.1/35.9 → 35.7/37.8/36.5 → 35.3/38.4/37.8, rough plastic (glossy
#: templates) 29.3/32.4/22.2 → 28.1/33.2/26.3 → 28.7/33.8/27.5.
DEFAULT_CALIBRATION = 0.75

#: ``M``, references blended per synthesized image (Eq. 8), in ``synthesize_btf``, ``synthesize``
#: and the pipeline.  Three render closer to the ground truth than one or two in scenes
#: (``scripts/eval_scene.py``: higher PSNR and lower FLIP on all nine tuning scenes than two): the
#: Eq. 8 blend of more copies averages out a single copy's block seams and misplaced highlights.
DEFAULT_REFS = 3


@dataclass
class SynthesisConfig:
    """Everything one synthesis process needs (picklable; sent to workers).

    Attributes
    ----------
    samples : str
        Sample set folder.
    height : ndarray ``(H, W)``
        Height field on the output grid, pixel-spacing units.
    albedo : ndarray ``(H, W[, 3])`` or None
    settings : ndarray ``(N, 4)``
        Target settings, degrees.
    refs : int
        ``M``, references per image (Eq. 8).
    beta, gamma : float
        Eq. 6 light weight; Eq. 8 coefficient (per radian).
    isotropic : bool
        Eq. 7 (rotated/reflected references) instead of Eq. 6.
    interpolation : ``"eq8"`` | ``"quadrilinear"``
    template_albedo : bool
        Templates rendered with the albedo's luminance instead of a constant.
    template_spp : int
    block : BlockCopyParams
    registered : bool
        The height field lies on the samples' pixel grid (recovered from
        them): unwarped references get the spatial term.
    periodic : bool
        Sample images wrap at their borders.
    seed : int
    cache_size : int
        Warped references kept (with their search trees).
    resample : ``"nearest"`` | ``"bilinear"``
        Interpolation of the reference rotation (:func:`.reference.warp_reference`).
    irradiance : bool
        ``cos θ_lT / cos θ_lS`` scaling of the references (off in the paper).
    method : ``"blockcopy"`` | ``"coherent"``
        The paper's template-guided block copy, or the coherent gather of
        :mod:`.coherent` (needs ``coords``; templates only for relighting).
    coords : ndarray ``(h, w, 2)`` or None
        Sample-image ``(row, col)`` of every output texel (the geometry
        synthesis' coordinate map): ``coherent`` reads through it;
        ``blockcopy`` uses it as the anchor of its spatial term (``coherence``).
    coherence : float
        ``blockcopy`` with ``coords``: λ of the spatial term that pulls each
        block of an unrotated, rectified reference toward the sample point
        the coordinate map gives its centre (:func:`.blockcopy.block_copy`'s
        ``anchor``; normalized-SSD units per pixel of displacement).  The
        images of all settings then copy the same sample points wherever the
        template allows it, so render-time blending of neighbouring settings
        does not average unrelated texture; 0 = the paper's free choice.
    calibration : float
        ``blockcopy`` with ``relight``: exponent ``κ`` of the calibration of
        each reference's gain to the template's brightness, 0 to 1 (see
        :func:`calibrated_gain`); 0 = the brightness ratio alone.
    template_lobe : dict or None
        A :class:`.gloss.GlossLobe` (as a dict) the templates are rendered
        with, over the albedo; None = Lambertian templates (the paper's).
    relight : bool
        ``coherent``: scale each reference by the template shading ratio
        (:func:`.coherent.relight_ratio`), so its light direction becomes the
        target's.  ``blockcopy``: scale each reference's copied pixels by the
        ratio of the template's mean at the target to its mean at the
        reference's own setting (:func:`relight_gain`), so the image gets the
        target's brightness instead of the nearest sample's.
    """

    samples: str
    height: np.ndarray
    albedo: np.ndarray | None
    settings: np.ndarray
    refs: int = 1
    beta: float = 1.0
    gamma: float = 8.0
    isotropic: bool = True
    interpolation: str = "eq8"
    template_albedo: bool = False
    template_spp: int = 8
    block: BlockCopyParams = field(default_factory=BlockCopyParams)
    registered: bool = False
    periodic: bool = False
    seed: int = 0
    cache_size: int = 8
    resample: str = "nearest"
    irradiance: bool = False
    method: str = "blockcopy"
    coords: np.ndarray | None = None
    relight: bool = True
    coherence: float = 0.0
    template_lobe: dict | None = None
    calibration: float = 0.0

    @classmethod
    def from_description(cls, params: dict, samples: str, height: np.ndarray, albedo, settings,
                         coords=None) -> "SynthesisConfig":
        """The configuration a BTF was made with, from its stored :meth:`describe` and its inputs.

        ``height``, ``albedo`` and ``coords`` must be the arrays the BTF was
        made from (they are checked against the stored checksums), so readers
        such as the report show the stages of the very configuration that made
        the images, never one rebuilt from defaults.
        """
        p = dict(params)
        cfg = cls(samples=str(samples), height=np.asarray(height, np.float32),
                  albedo=None if albedo is None else np.asarray(albedo, np.float32),
                  settings=np.asarray(settings, np.float64), refs=int(p["refs"]), beta=float(p["beta"]),
                  gamma=float(p["gamma"]), isotropic=bool(p["isotropic"]), interpolation=p["interpolation"],
                  template_albedo=bool(p["template_albedo"]), template_spp=int(p["template_spp"]),
                  block=BlockCopyParams(**p["block"]), registered=bool(p["registered"]),
                  periodic=bool(p["periodic_samples"]), seed=int(p["seed"]), resample=p["resample"],
                  irradiance=bool(p["irradiance"]), method=p["method"], relight=bool(p["relight"]),
                  coherence=float(p.get("coherence", 0.0)), coords=coords,
                  template_lobe=p.get("template_lobe"), calibration=float(p.get("calibration", 0.0)))
        got = cfg.describe()
        for k in ("height_sha1", "albedo_sha1", "coords_sha1"):
            if k in p and got[k] != p[k]:
                raise ValueError(f"{k.split('_')[0]} differs from the one the BTF was made with")
        return cfg

    def describe(self) -> dict:
        """The parameters that determine the images (stored in the BTF header)."""
        return {"refs": int(self.refs), "beta": float(self.beta), "gamma": float(self.gamma),
                "isotropic": bool(self.isotropic), "interpolation": self.interpolation,
                "template_albedo": bool(self.template_albedo), "template_spp": int(self.template_spp),
                "block": self.block.as_dict(), "registered": bool(self.registered),
                "registered_spatial_weight": REGISTERED_SPATIAL_WEIGHT if self.registered else 0.0,
                "periodic_samples": bool(self.periodic), "seed": int(self.seed),
                "resample": self.resample, "irradiance": bool(self.irradiance),
                "method": self.method, "relight": bool(self.relight), "coherence": float(self.coherence),
                "coords_sha1": None if self.coords is None else _sha1(self.coords),
                "height_sha1": _sha1(self.height),
                "albedo_sha1": None if self.albedo is None else _sha1(self.albedo),
                # Only present with a lobe: the parameters of a BTF with Lambertian templates compare
                # equal to those of a header written without the field (resume).
                **({} if self.template_lobe is None else {"template_lobe": dict(self.template_lobe)}),
                **({} if self.calibration == 0 else {"calibration": float(self.calibration)})}


def relight_gain(target_template, sample_template) -> float:
    """Brightness ratio of the target setting to a sample's: ``mean(T_target) / mean(T_sample)``.

    Either argument may be a template image or its mean already taken.

    Both templates are renders of the same height field (and albedo) at the
    two settings, so the ratio carries the change of foreshortening and
    cast shadow between them, which the nearest sample's pixels do not.  It
    is clipped to ``[1 / RATIO_MAX, RATIO_MAX]`` (and 1 for a black sample
    template), as the coherent method's per-pixel ratios are.
    """
    den = float(np.mean(sample_template))
    if not den > 1e-12:
        return 1.0
    return float(np.clip(float(np.mean(target_template)) / den, 1.0 / RATIO_MAX, RATIO_MAX))


def calibrated_gain(gain: float, sample_template_mean: float, sample_mean: float, kappa: float) -> float:
    """A relighting gain moved toward the template's absolute brightness: ``gain · (T_s / I_s)^κ``.

    ``gain`` (:func:`relight_gain`) carries the template's change of
    brightness from the sample's setting to the target's, so the result keeps
    the sample's own level.  Where the template at the sample's setting
    (``T_s``, the synthesized relief rendered there) is darker or brighter
    than the sample itself (``I_s``), the sample's brightness belongs to
    another relief: a highlight flashing off facets the synthesized height
    field does not have.  With ``κ = 1`` the copy takes the template's
    brightness at the target, ``T_t / I_s``; with ``κ = 0`` the ratio alone.
    The factor is clipped to ``[1 / RATIO_MAX, RATIO_MAX]``.
    """
    if kappa == 0 or not (sample_template_mean > 1e-12 and sample_mean > 1e-12):
        return float(gain)
    f = float(np.clip((sample_template_mean / sample_mean) ** float(kappa), 1.0 / RATIO_MAX, RATIO_MAX))
    return float(gain) * f


def _sha1(a: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(a, dtype=np.float32).tobytes()).hexdigest()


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
        if cfg.method not in ("blockcopy", "coherent"):
            raise ValueError(f"method must be 'blockcopy' or 'coherent', got {cfg.method!r}")
        self.templates = None
        if cfg.method == "coherent" and (cfg.coords is None or cfg.isotropic):
            raise ValueError("coherent synthesis needs coords and Eq. 6 references (isotropic=False)")
        if cfg.method == "blockcopy" or cfg.relight:
            maxt = float(np.max(cfg.settings[:, [0, 2]])) if len(cfg.settings) else 81.0
            if cfg.relight:  # the samples' own settings are rendered too (relighting templates)
                maxt = max(maxt, float(np.max(self.samples.settings[:, [0, 2]])))
            lobe = cfg.template_lobe
            self.templates = TemplateRenderer(cfg.height, cfg.albedo, cfg.template_albedo, cfg.template_spp,
                                              max_theta_deg=max(maxt, 1.0),
                                              bsdf=None if lobe is None else lobe_bsdf(lobe),
                                              albedo_key="reflectance" if lobe is None else "diffuse_reflectance",
                                              albedo_scale=1.0 if lobe is None else lobe["diffuse_scale"])
        self.grid = detect_regular_grid(self.samples.settings) if cfg.interpolation == "quadrilinear" else None
        if cfg.interpolation == "quadrilinear" and self.grid is None:
            raise InputError(self.samples.root / "samples.json",
                             "quadrilinear interpolation needs samples on a full regular grid")
        if cfg.interpolation not in ("eq8", "quadrilinear"):
            raise ValueError(f"interpolation must be 'eq8' or 'quadrilinear', got {cfg.interpolation!r}")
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

    def choices(self, i: int) -> list[ReferenceChoice]:
        """References of target ``i`` with their weights."""
        t = self.cfg.settings[i]
        if self.grid is not None:
            return quadrilinear_choices(t, self.samples.settings, self.grid)
        return choose_references(t, self.samples.settings, self.cfg.refs, self.cfg.beta, self.cfg.gamma,
                                 self.cfg.isotropic)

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
        tpl = self.template(i)
        refs = [self.reference(c, t) for c in ch]
        gains = None
        if self.cfg.relight:
            gains = [calibrated_gain(relight_gain(tpl, self.sample_brightness(c.index)), self.sample_brightness(c.index),
                                     self.sample_mean(c.index), self.cfg.calibration) for c in ch]
            if self.cfg.irradiance:  # warp_reference already scaled by cos θ_lT / cos θ_lS
                gains = [g * np.cos(np.radians(self.samples.settings[c.index, 2])) / np.cos(np.radians(t[2]))
                         for g, c in zip(gains, ch)]
        anchors = [self.cfg.coords if self.anchored(c) else None for c in ch]
        res = synthesize_image(tpl, refs, [c.weight for c in ch], seed=[self.cfg.seed, i], trace=trace, gains=gains,
                               anchors=anchors, chroma=self.target_chroma)
        return res, tpl, ch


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


# ----------------------------------------------------------------------------- entry point
def _resample(height: np.ndarray, albedo, size: int, where=None):
    """Resample height (and albedo) to ``size``×``size``; heights scale with the pixel spacing.

    ``where``: the height field's file, named by the error for a non-square one.
    """
    from skimage.transform import resize
    H, W = height.shape
    if (H, W) == (size, size):
        return height, albedo
    if H != W:
        raise InputError(where, f"size needs a square height field, got {W}x{H} (resample it, or leave size out)")
    f = size / H
    h = resize(height.astype(np.float64), (size, size), order=1, anti_aliasing=f < 1, mode="wrap") * f
    a = None if albedo is None else resize(np.asarray(albedo, np.float64), (size, size) + albedo.shape[2:],
                                           order=1, anti_aliasing=f < 1, mode="wrap")
    return h.astype(np.float32), None if a is None else a.astype(np.float32)


def _resolve_settings(settings) -> np.ndarray:
    if isinstance(settings, (str, os.PathLike)):
        from ..io.settings import resolve_settings
        return resolve_settings(str(settings))
    s = np.asarray(settings, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 4 or len(s) == 0:
        raise InputError(None, f"settings must be an (N, 4) array of degrees, got shape {s.shape}")
    return s


def synthesize_btf(samples, height, out, albedo=None, settings="grid:5x12", size: int | None = None,
                   refs: int = DEFAULT_REFS, workers: int = 1, scheduler: str | None = None, resume: bool = False, seed: int = 0, progress: bool = True,
                   beta: float = 1.0, gamma: float = 8.0, isotropic: bool = True, interpolation: str = "eq8",
                   template_albedo: bool | None = None, template_spp: int = 8,
                   block: BlockCopyParams | dict | None = None,
                   registered: bool = False, periodic: bool | None = None, resample: str = "nearest",
                   irradiance: bool = False, pixel_type: str = "half",
                   height_source: str | None = None, limit: int | None = None, callback=None,
                   method: str = "blockcopy", coords=None, recovered=None, relight: bool = True,
                   coherence: float = 0.0, template_gloss="auto", calibration: float = DEFAULT_CALIBRATION) -> BTF:
    """Synthesize a BTF (paper Sec. 6) and write it to ``out``.

    Parameters
    ----------
    samples : SampleSet or path-like
        The real sample images (rectified or view-plane).
    height : ndarray ``(H, W)`` or path-like
        Height field (recovered or synthesized), pixel-spacing units.
    out : path-like
        The BTF folder to create (or to continue with ``resume``).
    albedo : ndarray ``(H, W[, 3])`` or path-like, optional
        Used by the templates with ``template_albedo``.
    settings : str or array_like ``(N, 4)``
        ``"grid:5x12"`` (the paper's 3600), any ``"grid:NTxNP"``, ``"curet"``,
        a settings file, or an array of degrees.
    size : int, optional
        Output side in pixels; the height field (and albedo) is resampled to
        it, heights scaled by the same factor (slopes, hence shading, kept).
        Default: the height field's own size.
    refs : int
        ``M`` references per image, blended with Eq. 8 (:data:`DEFAULT_REFS`; the paper uses 1).
    workers : int
        Local worker processes (1: this process).
    scheduler : str, optional
        Address of a Dask scheduler whose workers synthesize the images
        (:mod:`mitsuba_btf.execution`; then leave ``workers`` at 1).  The
        samples travel with the job, so the cluster needs no access to them.
    resume : bool
        Continue an unfinished BTF with the same settings and parameters.
    seed : int
        Images depend on ``(seed, setting index)`` only.
    progress : bool
        tqdm bar: settings done, images/s, ETA.
    beta, gamma : float
        Eq. 6 light weight; Eq. 8 coefficient per radian.
    isotropic : bool
        Eq. 7 nearest references (rotation about the normal, reflection).
    interpolation : ``"eq8"`` | ``"quadrilinear"``
        Quadrilinear needs samples on a full regular grid.
    template_albedo : bool, optional
        Templates with the given albedo (luminance) instead of a constant.
        Default: on whenever an albedo is given (``scripts/eval_scene.py``:
        scenes keep the material's colours; off, they turn gray).
    template_spp : int
        Samples per pixel of the templates.
    block : BlockCopyParams or dict, optional
        Block-copy tuning.  A dict (or None) that leaves ``colour_weight`` out
        gets :data:`DEFAULT_COLOUR_WEIGHT` when the albedo and the samples are
        RGB (colour-aware matching), else 0.
    registered : bool
        The height field was recovered from these samples on their pixel
        grid: unwarped references prefer blocks near the same surface point.
    periodic : bool, optional
        Sample images wrap at their borders; default: True for sets written
        by the capture simulator of periodic materials.
    resample : ``"nearest"`` | ``"bilinear"``
        Interpolation of rotated references (nearest keeps sample pixels).
    irradiance : bool
        Scale references by ``cos θ_lT / cos θ_lS`` (not in the paper).
    pixel_type : ``"half"`` | ``"float"``
    height_source : str, optional
        What to record as the height field's origin (default: its path, or "array").  The
        metadata's ``height_file`` is the absolute path of the height EXR when ``height`` is
        one (None for an array: ``height_source`` may name heights that were cropped or
        detrended since).
    limit : int, optional
        Synthesize at most this many missing images now (benchmarks; resume later).
    callback : callable, optional
        Called as ``callback(index)`` after each image is written.
    method : ``"blockcopy"`` | ``"coherent"``
        The paper's template-guided block copy (default), or the coherent
        gather of :mod:`.coherent`: all settings read through one coordinate
        map, Eq. 6 references (``isotropic`` is ignored), relit by template
        ratios (``relight``): a BTF close to low rank (it compresses).
    coords : ndarray ``(h, w, 2)`` or path-like, optional
        The source map, ``(row, col)`` per output texel — an array or the EXR
        of ``synth-height --coords-out`` (it must have the output's size).
        ``coherent`` reads every setting through it; ``blockcopy`` anchors its
        blocks to it with weight ``coherence``.
    recovered : path-like, optional
        ``coherent``: the recovery folder (or its ``recover.json``) of the
        exemplar ``coords`` points into; its crop and size map the positions
        onto the sample images.  Default: ``coords`` are sample-image pixels.
    relight : bool
        Template-ratio relighting (default on): ``coherent``, a per-pixel
        shading ratio per reference; ``blockcopy``, a brightness gain per
        reference (:func:`relight_gain`).  Off: the images' pixels are the
        sample pixels themselves (the paper).
    coherence : float
        ``blockcopy`` with ``coords``: weight of the pull toward the map's
        sample points (see :class:`SynthesisConfig`); 0 = off.
    template_gloss : ``"auto"``, bool, dict or GlossLobe
        Templates with a specular lobe over the albedo, so that they show
        where highlights fall and the relighting gains follow them.
        ``"auto"`` (default): fitted to the samples on the ``recovered``
        geometry (:func:`.gloss.fit_gloss_to_recovery`) when a recovery folder
        is given, the samples are rectified and the templates use the albedo;
        kept only where it explains the samples better than a matte surface.
        ``True``: the same, and an error where it cannot be fitted.  A dict or
        :class:`.gloss.GlossLobe`: that lobe.  ``None``/``False``: Lambertian
        templates (the paper's).
    calibration : float
        ``blockcopy`` with ``relight``: ``κ`` in ``[0, 1]``, how far each
        reference's brightness moves from the sample's own toward the
        template's (:func:`calibrated_gain`); 0 = off (the brightness ratio
        alone).  Default :data:`DEFAULT_CALIBRATION`: where the sample's
        brightness comes from relief the synthesized height field does not
        have (a highlight off facets it lacks), the copy follows the
        rendering of the relief it is for.

    Returns
    -------
    BTF
        The opened BTF (complete unless ``limit`` stopped early).
    """
    # A parent that is a file, or an output inside the samples it reads: refused before any work.
    check_output(out, overwrite=True, folder=True, inputs=(samples.root if isinstance(samples, SampleSet) else samples,))
    s = samples if isinstance(samples, SampleSet) else load_sample_set(samples)
    h = load_height(height)
    a = None if albedo is None else load_albedo(albedo, h.shape)
    if template_albedo and a is None:
        raise InputError(None, "template_albedo needs an albedo map")
    if template_albedo is None:
        # Templates with the albedo let the matching see which sample points are light and dark
        # material, not only lit and shadowed relief: without it, the copies of one texel at
        # different settings come from unrelated points, and scenes blending them lose the colours.
        template_albedo = a is not None
    src_map = None
    if method == "coherent":
        if size is not None:
            raise InputError(None, "coherent synthesis keeps the coordinate map's size: do not pass size")
        src_map = _source_map(coords, recovered, s, h.shape)
        isotropic = False
    elif method != "blockcopy":
        raise InputError(None, f"method must be 'blockcopy' or 'coherent', got {method!r}")
    if not (np.isfinite(calibration) and 0 <= calibration <= 1):
        raise InputError(None, f"calibration must be a number in [0, 1], got {calibration}")
    if not (np.isfinite(coherence) and coherence >= 0):
        raise InputError(None, f"coherence must be a finite number >= 0, got {coherence}")
    if size is not None:
        if int(size) < 8:
            raise InputError(None, f"must be >= 8 pixels, got {size}", param="size")
        if registered and int(size) != h.shape[0]:
            raise InputError(None, "registered synthesis keeps the samples' grid: do not resample (size)")
        h, a = _resample(h, a, int(size), height if isinstance(height, (str, os.PathLike)) else None)
    if method == "blockcopy" and coords is not None:
        src_map = _source_map(coords, recovered, s, h.shape)
    tset = _resolve_settings(settings)
    lobe = _template_lobe(template_gloss, s, recovered, bool(template_albedo), method, relight)
    if periodic is None:
        periodic = bool(s.rectified and "capture" in s.meta)
    if isinstance(block, BlockCopyParams):
        bp = block
    else:
        colour = a is not None and a.ndim == 3 and a.shape[2] == 3 and s.image(0).ndim == 3 and method == "blockcopy"
        bp = BlockCopyParams(**{"colour_weight": DEFAULT_COLOUR_WEIGHT if colour else 0.0, **(block or {})})
    cfg = SynthesisConfig(samples=str(s.root), height=h, albedo=a, settings=tset, refs=int(refs), beta=beta,
                          gamma=gamma, isotropic=bool(isotropic), interpolation=interpolation,
                          template_albedo=bool(template_albedo), template_spp=int(template_spp), block=bp,
                          registered=bool(registered), periodic=bool(periodic), seed=int(seed),
                          resample=resample, irradiance=bool(irradiance), method=method, coords=src_map,
                          relight=bool(relight), coherence=float(coherence), template_lobe=lobe,
                          calibration=float(calibration) if method == "blockcopy" and relight else 0.0)
    channels = s.image(0).shape[2] if s.image(0).ndim == 3 else 1
    params = cfg.describe()
    meta = {"material": s.material, "source_samples": str(s.root),
            "height_field": height_source or (str(height) if isinstance(height, (str, os.PathLike)) else "array"),
            # Where readers of the BTF (scene-assets' Fig. 9 bump map) find these very heights again.
            "height_file": _existing_file(height),
            "albedo": (str(albedo) if isinstance(albedo, (str, os.PathLike)) else ("array" if a is not None else None)),
            "radiometry": (("pixels are copied from the sample images" if not relight else
                            "pixels are sample pixels times template shading ratios" if method == "coherent" else
                            "pixels are sample pixels times one template brightness ratio per reference")
                           + ", so values keep their radiometric convention"
                           + (" (linear radiance under a unit-irradiance directional light, the capture simulator's)"
                              if "capture" in s.meta else f" ({s.encoding} decoded to linear)")),
            "isotropic": bool(isotropic),
            "synthesis": ("Liu, Yu & Shum 2001, Sec. 6 (mitsuba_btf.synthesis)" if method == "blockcopy" else
                          "coherent gather through the geometry-synthesis coordinate map (mitsuba_btf.synthesis.coherent)"),
            "params": params}
    with Executor(workers, scheduler) as ex:  # an unreachable scheduler is refused before anything is written
        btf = BTF.create(out, tset, h.shape + (channels,), meta, pixel_type=pixel_type, resume=resume)
        with exclusive_writer(btf.path):  # a second synthesis into the same BTF is refused
            _synthesize_missing(btf, cfg, s, params, meta, ex, resume, limit, progress, callback)
    return btf


def _synthesize_missing(btf: BTF, cfg: SynthesisConfig, samples: SampleSet, params: dict, meta: dict,
                        ex: Executor, resume: bool, limit, progress: bool, callback) -> None:
    """Synthesize the BTF's missing images (at most ``limit``) on ``ex`` and write them as they come."""
    old = btf.meta.get("params") if resume else None
    if old not in (None, params):
        raise InputError(Path(btf.path) / "btf.json", "cannot resume: synthesis parameters differ from this run's ("
                         + describe_differences(old, params) + ")")
    if resume and btf.meta.get("height_file") is None and meta["height_file"] is not None:
        btf.update_meta(height_file=meta["height_file"])  # a header without the field gets it
    missing = btf.missing()
    todo = missing if limit is None else missing[:max(0, int(limit))]
    if not todo:
        return
    with progress_bar(progress, len(cfg.settings), "synthesize", len(cfg.settings) - len(missing),
                      smoothing=0.05) as advance:
        for i, img in ex.map(SynthesisJob(cfg, _job_samples(cfg, samples, ex, len(todo))), todo):
            btf.write(i, img)
            advance()
            if callback is not None:
                callback(i)


def _template_lobe(template_gloss, samples: SampleSet, recovered, template_albedo: bool, method: str,
                   relight: bool) -> dict | None:
    """The templates' specular lobe as a dict, or None (see ``synthesize_btf(template_gloss=)``)."""
    if template_gloss is None or template_gloss is False:
        return None
    if isinstance(template_gloss, GlossLobe):
        return template_gloss.as_dict()
    if isinstance(template_gloss, dict):
        try:
            return GlossLobe(**template_gloss).as_dict()
        except TypeError as e:
            raise InputError(None, f"template_gloss: a lobe needs alpha, specular, diffuse_scale and gain ({e})") \
                from None
    if template_gloss not in ("auto", True):
        raise InputError(None, f"template_gloss must be 'auto', a bool or a lobe, got {template_gloss!r}")
    needs = []
    if recovered is None:
        needs.append("a recovery folder (recovered)")
    if not samples.rectified:
        needs.append("rectified samples")
    if not template_albedo:
        needs.append("templates with the albedo")
    if method == "coherent" and not relight:
        needs.append("templates (relight)")
    if needs:
        if template_gloss is True:
            raise InputError(None, "template_gloss needs " + ", ".join(needs))
        return None
    lobe = fit_gloss_to_recovery(samples, recovered)
    return None if lobe is None else lobe.as_dict()


def _existing_file(path) -> str | None:
    """Absolute path of ``path`` when it names an existing file, else None (arrays, odd names)."""
    if not isinstance(path, (str, os.PathLike)):
        return None
    try:
        return str(Path(path).resolve()) if Path(path).is_file() else None
    except OSError:  # e.g. a name too long for the file system
        return None


def _source_map(coords, recovered, samples: SampleSet, height_shape) -> np.ndarray:
    """The coherent method's map onto the sample images, validated (float32 ``(h, w, 2)``)."""
    import json
    where = coords if isinstance(coords, (str, os.PathLike)) else None
    if coords is None:
        raise InputError(None, "{method} needs {coords}: the height synthesis' coordinate map",
                         fixes={"method": "coherent", "coords": "MAP"})
    c = read_image(coords) if where is not None else np.asarray(coords)
    if c.ndim != 3 or c.shape[2] < 2:
        raise InputError(where, f"coordinate map must have (row, col) channels, got shape {c.shape}")
    if c.shape[:2] != tuple(height_shape):
        raise InputError(where, f"coordinate map {c.shape[1]}x{c.shape[0]} differs from the height field "
                                f"{height_shape[1]}x{height_shape[0]}")
    c = c[..., :2]
    ref = samples.image(0)
    if recovered is not None:
        rj = Path(recovered)
        rj = rj / "recover.json" if rj.is_dir() else rj
        try:
            info = json.loads(rj.read_text())
            ex_shape = tuple(int(v) for v in info["size"])
            crop = info.get("crop") or (0, 0, ref.shape[1], ref.shape[0])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(rj, f"cannot read the recovery's size and crop ({e})") from None
        c = exemplar_to_sample_coords(c, ex_shape, crop)
    return check_coords(c, ref.shape, where)


def _job_samples(cfg: SynthesisConfig, samples: SampleSet, ex: Executor, n_tasks: int) -> SampleSet | None:
    """The sample set a job carries: all of it for a cluster, none for local processes (they read its folder)."""
    if ex.remote:
        samples.images()  # loaded here (and the mask): the cluster's workers may not see this machine's files
        samples.mask()
        return samples
    if ex.workers == 1 or n_tasks == 1:
        return samples
    on_disk = load_sample_set(cfg.samples, check_images=False)
    if on_disk.settings.shape != samples.settings.shape or not np.allclose(on_disk.settings, samples.settings):
        # Local workers load the set from its folder; an edited in-memory set would silently differ.
        raise ValueError("workers > 1 need the sample set as written in its folder (this one was modified)")
    return None
