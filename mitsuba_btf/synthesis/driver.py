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
from .coherent import (RATIO_MAX, check_coords, coherent_image, exemplar_to_sample_coords, identity_coords,
                       relight_confidence, relight_ratio)
from .reference import ReferenceChoice, choose_references, warp_reference
from .options import (DEFAULT_CALIBRATION, DEFAULT_COLOUR_WEIGHT, DEFAULT_REFS, SynthesisOptions,  # noqa: F401
                      check_options)
from .layout import choose_relief, layout_blend
from .template import TemplateRenderer, sink_outside, template_seed

__all__ = ["SynthesisConfig", "Synthesizer", "synthesize_btf", "REGISTERED_SPATIAL_WEIGHT", "DEFAULT_COLOUR_WEIGHT",
           "DEFAULT_CALIBRATION", "DEFAULT_REFS", "calibrated_gain", "relight_gain", "load_height"]

#: The gain bound and copy level of BTFs whose header has no ``gain_max`` / ``part_level`` (made
#: before the options existed).
LEGACY_GAIN_MAX = RATIO_MAX
LEGACY_PART_LEVEL = "copied"

#: Samples whose ``T_s / I_s`` give the templates' level for ``calibration_level="median"``.
LEVEL_SAMPLES = 24

#: λ of the spatial term used with ``registered=True`` (see :class:`BlockCopyParams`):
#: a 3-pixel displacement costs about as much as a typical good match (normalized SSD ~0.01).
REGISTERED_SPATIAL_WEIGHT = 0.03


@dataclass
class SynthesisConfig:
    """:class:`.options.SynthesisOptions` resolved against the inputs: what one synthesis process needs.

    Picklable; sent to the workers.  The attributes named as the options'
    mean the same and have the same defaults (one source:
    :mod:`.options`); the others are the options' values after
    :func:`synthesize_btf` has read and checked the inputs:

    Attributes
    ----------
    samples : str
        Sample set folder.
    height : ndarray ``(H, W)``
        Height field on the output grid, pixel-spacing units.
    albedo : ndarray ``(H, W[, 3])`` or None
        On the output grid.
    settings : ndarray ``(N, 4)``
        Target settings, degrees.
    template_albedo : bool
        Resolved: ``None`` becomes "an albedo is given".
    block : BlockCopyParams
        Resolved (the colour term's default applied).
    periodic : bool
        Resolved (False when not given).
    coords : ndarray ``(h, w, 2)`` or None
        Sample-image ``(row, col)`` of every output texel (the map of
        ``coords``/``recovered``, in sample-image pixels).
    template_lobe : dict or None
        The :class:`.gloss.GlossLobe` (as a dict) the templates are rendered
        with, over the albedo (``template_gloss`` resolved: fitted, given or
        none); None = Lambertian templates (the paper's).
    layout : bool
        Resolved ``layout_copy``: the layout rule is on (``coords`` is then
        the map of the output texels onto the sample images, the identity
        through the recovery's crop at the samples' own layout).
    template_relief : float
        Resolved under the layout rule (``"auto"`` chosen by
        :meth:`Synthesizer.choose_relief`); unused without it.
    template_normals : ndarray ``(H, W, 3)`` or None
        The templates' shading normals: the recovery's ``normals.exr`` at
        the samples' own layout, else None (the height field's own).
    calibration : float
        0 unless ``method="blockcopy"`` and ``relight``.
    calibration_level : str
        ``"absolute"`` where ``calibration`` is 0.
    gain_max, part_level
        As the options; inert without ``relight`` (they shape the relighting gains).
    cache_size : int
        Warped references kept (with their search trees) per process.
    """

    samples: str
    height: np.ndarray
    albedo: np.ndarray | None
    settings: np.ndarray
    refs: int = SynthesisOptions.refs
    beta: float = SynthesisOptions.beta
    gamma: float = SynthesisOptions.gamma
    isotropic: bool = SynthesisOptions.isotropic
    interpolation: str = SynthesisOptions.interpolation
    template_albedo: bool | None = None
    template_spp: int = SynthesisOptions.template_spp
    block: BlockCopyParams = field(default_factory=BlockCopyParams)
    registered: bool = SynthesisOptions.registered
    periodic: bool = False
    seed: int = SynthesisOptions.seed
    cache_size: int = 8
    resample: str = SynthesisOptions.resample
    irradiance: bool = SynthesisOptions.irradiance
    method: str = SynthesisOptions.method
    coords: np.ndarray | None = None
    relight: bool = SynthesisOptions.relight
    coherence: float = SynthesisOptions.coherence
    layout_copy: str = SynthesisOptions.layout_copy
    layout: bool = False
    template_relief: object = SynthesisOptions.template_relief
    template_normals: np.ndarray | None = None
    template_lobe: dict | None = None
    calibration: float = SynthesisOptions.calibration
    calibration_level: str = SynthesisOptions.calibration_level
    gain_max: float = SynthesisOptions.gain_max
    part_level: str = SynthesisOptions.part_level

    def __post_init__(self):
        if self.template_albedo is None:
            self.template_albedo = self.albedo is not None
        check_options(self)
        if self.method == "coherent" and (self.coords is None or self.isotropic):
            raise InputError(None, "coherent synthesis needs coords and Eq. 6 references (isotropic=False)",
                             param="method")

    @classmethod
    def resolve(cls, options: SynthesisOptions, samples: SampleSet, height, albedo=None) -> "SynthesisConfig":
        """The configuration ``options`` give with these inputs, read and checked (InputError otherwise).

        ``height`` and ``albedo`` are arrays or files (resampled to
        ``options.size``); the settings, the coordinate map and the templates'
        lobe (fitted to the samples for ``template_gloss="auto"``) are resolved
        here, so workers receive only arrays and plain values.
        """
        o = options
        h = load_height(height)
        a = None if albedo is None else load_albedo(albedo, h.shape)
        if o.template_albedo and a is None:
            raise InputError(None, "needs an albedo map", param="template_albedo")
        # Templates with the albedo let the matching see which sample points are light and dark
        # material, not only lit and shadowed relief: without it, the copies of one texel at
        # different settings come from unrelated points, and scenes blending them lose the colours.
        template_albedo = a is not None if o.template_albedo is None else bool(o.template_albedo)
        settings = _resolve_settings(o.settings)
        src_map = None
        if o.method == "coherent":
            src_map = _source_map(o.coords, o.recovered, samples, h.shape)
        if o.size is not None:
            if o.registered and int(o.size) != h.shape[0]:
                raise InputError(None, "registered synthesis keeps the samples' grid: do not resample (size)")
            h, a = _resample(h, a, int(o.size), height if isinstance(height, (str, os.PathLike)) else None)
        if o.method == "blockcopy" and o.coords is not None:
            src_map = _source_map(o.coords, o.recovered, samples, h.shape)
        layout = _layout_applies(o, samples, h, src_map)
        if layout and src_map is None:
            src_map = _source_map(identity_coords(h.shape), o.recovered, samples, h.shape)
        lobe = _template_lobe(o.template_gloss, samples, o.recovered, template_albedo, o.method, o.relight)
        periodic = bool(samples.rectified and "capture" in samples.meta) if o.periodic is None else bool(o.periodic)
        calibration = float(o.calibration) if o.method == "blockcopy" and o.relight else 0.0
        normals = _recovered_normals(o.recovered, h.shape) if layout and o.coords is None else None
        cfg = cls(samples=str(samples.root), height=h, albedo=a, settings=settings,
                   refs=int(o.refs), beta=float(o.beta), gamma=float(o.gamma),
                   isotropic=bool(o.isotropic) and o.method != "coherent" and not layout,
                   interpolation=o.interpolation,
                   template_albedo=template_albedo, template_spp=int(o.template_spp),
                   block=_block_params(o, a, samples), registered=bool(o.registered), periodic=periodic,
                   seed=int(o.seed), resample=o.resample, irradiance=bool(o.irradiance), method=o.method,
                   coords=src_map, relight=bool(o.relight), coherence=float(o.coherence), template_lobe=lobe,
                   layout_copy=o.layout_copy, layout=layout, template_relief=o.template_relief,
                   template_normals=normals,
                   calibration=calibration, calibration_level=o.calibration_level if calibration else "absolute",
                   gain_max=float(o.gain_max), part_level=o.part_level)
        if layout and o.template_relief == "auto":
            cfg.template_relief = Synthesizer(cfg, samples).choose_relief()[0]
        return cfg

    @classmethod
    def from_description(cls, params: dict, samples: str, height: np.ndarray, albedo, settings,
                         coords=None, normals=None) -> "SynthesisConfig":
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
                  layout_copy=p.get("layout_copy", "off"), layout="layout_copy" in p,
                  template_relief=float(p.get("template_relief", 1.0)), template_normals=normals,
                  template_lobe=p.get("template_lobe"), calibration=float(p.get("calibration", 0.0)),
                  calibration_level=p.get("calibration_level", "absolute"),
                  gain_max=float(p.get("gain_max", LEGACY_GAIN_MAX)), part_level=p.get("part_level", LEGACY_PART_LEVEL))
        got = cfg.describe()
        for k in ("height_sha1", "albedo_sha1", "coords_sha1", "normals_sha1"):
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
                **({} if self.calibration == 0 else {"calibration": float(self.calibration)}),
                **({} if self.calibration_level == "absolute" else {"calibration_level": self.calibration_level}),
                **({"layout_copy": self.layout_copy, "template_relief": float(self.template_relief),
                    "normals_sha1": None if self.template_normals is None else _sha1(self.template_normals)}
                   if self.layout else {}),
                # Present only where they differ from what BTFs made before them used.
                **({} if self.gain_max == LEGACY_GAIN_MAX else {"gain_max": float(self.gain_max)}),
                **({} if self.part_level == LEGACY_PART_LEVEL else {"part_level": self.part_level})}


def relight_gain(target_template, sample_template, limit: float = RATIO_MAX) -> float:
    """Brightness ratio of the target setting to a sample's: ``mean(T_target) / mean(T_sample)``.

    Either argument may be a template image or its mean already taken.

    Both templates are renders of the same height field (and albedo) at the
    two settings, so the ratio carries the change of foreshortening and
    cast shadow between them, which the nearest sample's pixels do not.  It
    is clipped to ``[1 / limit, limit]`` (and 1 for a black sample
    template); the default bound is the coherent method's per-pixel ratios'.
    """
    den = float(np.mean(sample_template))
    if not den > 1e-12:
        return 1.0
    return float(np.clip(float(np.mean(target_template)) / den, 1.0 / limit, limit))


def calibrated_gain(gain: float, sample_template_mean: float, sample_mean: float, kappa: float,
                    limit: float = RATIO_MAX) -> float:
    """A relighting gain moved toward the template's absolute brightness: ``gain · (T_s / I_s)^κ``.

    ``gain`` (:func:`relight_gain`) carries the template's change of
    brightness from the sample's setting to the target's, so the result keeps
    the sample's own level.  Where the template at the sample's setting
    (``T_s``, the synthesized relief rendered there) is darker or brighter
    than the sample itself (``I_s``), the sample's brightness belongs to
    another relief: a highlight flashing off facets the synthesized height
    field does not have.  With ``κ = 1`` the copy takes the template's
    brightness at the target, ``T_t / I_s``; with ``κ = 0`` the ratio alone.
    The factor is clipped to ``[1 / limit, limit]``.
    """
    if kappa == 0 or not (sample_template_mean > 1e-12 and sample_mean > 1e-12):
        return float(gain)
    f = float(np.clip((sample_template_mean / sample_mean) ** float(kappa), 1.0 / limit, limit))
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
    """Degrees ``(N, 4)`` of a settings name or file, or of an array (its shape checked by the options)."""
    if isinstance(settings, (str, os.PathLike)):
        from ..io.settings import resolve_settings
        return resolve_settings(str(settings))
    return np.asarray(settings, dtype=np.float64)


def synthesize_btf(samples, height, out, albedo=None, options: SynthesisOptions | None = None, *,
                   workers: int = 1, scheduler: str | None = None, resume: bool = False, progress: bool = True,
                   height_source: str | None = None, limit: int | None = None, callback=None, **option_values) -> BTF:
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
        Used by the templates (``template_albedo``) and the colour-aware
        matching; must have the height field's size.
    options : SynthesisOptions, optional
        The synthesis choices, each documented with its default in
        :class:`.options.SynthesisOptions` (default: all defaults).
    **option_values
        Any attribute of :class:`.options.SynthesisOptions` by name
        (``settings="grid:3x8", refs=2``), replacing the value in ``options``.
    workers : int
        Local worker processes (1: this process).
    scheduler : str, optional
        Address of a Dask scheduler whose workers synthesize the images
        (:mod:`mitsuba_btf.execution`; then leave ``workers`` at 1).  The
        samples travel with the job, so the cluster needs no access to them.
    resume : bool
        Continue an unfinished BTF with the same settings and options.
    progress : bool
        tqdm bar: settings done, images/s, ETA.
    height_source : str, optional
        What the BTF header records as its height field (default: ``height``'s path).
    limit : int, optional
        Synthesize at most this many missing images now (benchmarks; resume later).
    callback : callable, optional
        Called as ``callback(index)`` after each image is written.

    Returns
    -------
    BTF
        The opened BTF (complete unless ``limit`` stopped early).

    Raises
    ------
    InputError
        An option (named) or an input file that cannot be used, before anything is written.
    """
    opts = replace(options or SynthesisOptions(), **option_values)
    # A parent that is a file, or an output inside the samples it reads: refused before any work.
    check_output(out, overwrite=True, folder=True, inputs=(samples.root if isinstance(samples, SampleSet) else samples,))
    s = samples if isinstance(samples, SampleSet) else load_sample_set(samples)
    cfg = SynthesisConfig.resolve(opts, s, height, albedo)
    channels = s.image(0).shape[2] if s.image(0).ndim == 3 else 1
    params = cfg.describe()
    meta = {"material": s.material, "source_samples": str(s.root),
            "height_field": height_source or (str(height) if isinstance(height, (str, os.PathLike)) else "array"),
            # Where readers of the BTF (scene-assets' Fig. 9 bump map) find these very heights again.
            "height_file": _existing_file(height),
            "albedo": (str(albedo) if isinstance(albedo, (str, os.PathLike)) else ("array" if cfg.albedo is not None
                                                                                   else None)),
            "radiometry": _radiometry(s, cfg),
            "isotropic": bool(cfg.isotropic),
            "synthesis": ("Liu, Yu & Shum 2001, Sec. 6 (mitsuba_btf.synthesis)" if cfg.method == "blockcopy" else
                          "coherent gather through the geometry-synthesis coordinate map (mitsuba_btf.synthesis.coherent)"),
            "params": params}
    with Executor(workers, scheduler) as ex:  # an unreachable scheduler is refused before anything is written
        btf = BTF.create(out, cfg.settings, cfg.height.shape + (channels,), meta, pixel_type=opts.pixel_type,
                         resume=resume)
        with exclusive_writer(btf.path):  # a second synthesis into the same BTF is refused
            _synthesize_missing(btf, cfg, s, params, meta, ex, resume, limit, progress, callback)
    return btf


def _radiometry(samples: SampleSet, cfg: SynthesisConfig) -> str:
    """The BTF header's sentence on what its pixel values are."""
    how = ("pixels are copied from the sample images" if not cfg.relight else
           "pixels are sample pixels times template shading ratios" if cfg.method == "coherent" else
           "pixels are sample pixels times one template brightness ratio per reference")
    return (how + ", so values keep their radiometric convention"
            + (" (linear radiance under a unit-irradiance directional light, the capture simulator's)"
               if "capture" in samples.meta else f" ({samples.encoding} decoded to linear)"))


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


def _block_params(options: SynthesisOptions, albedo, samples: SampleSet) -> BlockCopyParams:
    """``options.block`` as BlockCopyParams; a dict or None without ``colour_weight`` gets the colour default."""
    if isinstance(options.block, BlockCopyParams):
        return options.block
    colour = (albedo is not None and albedo.ndim == 3 and albedo.shape[2] == 3 and samples.image(0).ndim == 3
              and options.method == "blockcopy")
    return BlockCopyParams(**{"colour_weight": DEFAULT_COLOUR_WEIGHT if colour else 0.0, **(options.block or {})})


def _existing_file(path) -> str | None:
    """Absolute path of ``path`` when it names an existing file, else None (arrays, odd names)."""
    if not isinstance(path, (str, os.PathLike)):
        return None
    try:
        return str(Path(path).resolve()) if Path(path).is_file() else None
    except OSError:  # e.g. a name too long for the file system
        return None


def _recovery_file(recovered, name: str) -> Path:
    """A file of a recovery folder, given the folder or its ``recover.json``."""
    r = Path(recovered)
    return (r if r.is_dir() else r.parent) / name


def _is_recovered_height(height: np.ndarray, recovered) -> bool:
    """Whether ``height`` is the recovery's own ``height.exr``: the samples' own layout, pixel for pixel."""
    f = _recovery_file(recovered, "height.exr")
    if not f.is_file():
        return False
    own = load_height(f)
    return own.shape == height.shape and np.array_equal(own, np.asarray(height, np.float32))


def _recovered_normals(recovered, shape) -> np.ndarray | None:
    """The recovery's ``normals.exr`` ``(H, W, 3)`` when it has the output grid ``shape``, else None."""
    f = _recovery_file(recovered, "normals.exr")
    if not f.is_file():
        return None
    n = read_image(f)
    return n.astype(np.float32) if n.ndim == 3 and n.shape[:2] == tuple(shape) and n.shape[2] == 3 else None


def _layout_applies(o: SynthesisOptions, samples: SampleSet, height: np.ndarray, src_map) -> bool:
    """Whether the layout rule (``layout_copy``) is on for these options and inputs."""
    if o.method != "blockcopy" or o.layout_copy == "off" or not o.relight or o.irradiance or not samples.rectified:
        return False
    if src_map is not None:
        return o.layout_copy == "map"
    return o.size is None and o.recovered is not None and _is_recovered_height(height, o.recovered)


def _source_map(coords, recovered, samples: SampleSet, height_shape) -> np.ndarray:
    """The coherent method's map onto the sample images, validated (float32 ``(h, w, 2)``)."""
    import json

    from ..recovery.from_samples import working_shape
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
            ex_shape = working_shape(info)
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
