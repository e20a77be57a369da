"""The options of BTF synthesis: one validated configuration object, each option with its default.

:class:`SynthesisOptions` is what a user chooses (the keyword arguments of
:func:`mitsuba_btf.synthesis.synthesize_btf`, the ``synthesize`` command's
flags, the pipeline's ``btf`` stage); :class:`.driver.SynthesisConfig` is the
same choices resolved against the inputs (settings as an array, the albedo's
``template_albedo``, the fitted template lobe…) and sent to the workers.  Both
take their defaults and their checks from this module, so the two cannot
drift apart (``tests/test_synthesis.py`` compares them field by field).

Usage::

    from mitsuba_btf.synthesis import SynthesisOptions, synthesize_btf

    opts = SynthesisOptions(settings="grid:3x8", refs=2)   # checked here, by parameter name
    synthesize_btf("samples", "height.exr", "out.btf", albedo="albedo.exr", options=opts)
    synthesize_btf("samples", "height.exr", "out.btf", refs=2)   # the same options as keywords

The module itself uses no renderer: checking options runs no synthesis code
(it only reads the fields of :class:`.blockcopy.BlockCopyParams` and the type
:class:`.gloss.GlossLobe`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields

import numpy as np

from ..directions import EQ8_BETA, EQ8_GAMMA
from ..errors import InputError

#: The BTF's view × light grid by default (θ × φ per hemisphere): the paper's 5 × 12 × 5 × 12 = 3600
#: settings, which ``scripts/eval_grid.py`` finds 0.7–1.6 dB closer to the material than 3 × 8.
DEFAULT_GRID = (5, 12)

#: ``M``, references blended per synthesized image (Eq. 8), in ``synthesize_btf``, ``synthesize``
#: and the pipeline.  Three render closer to the ground truth than one or two in scenes
#: (``scripts/eval_scene.py``: higher PSNR and lower FLIP on all nine tuning scenes than two): the
#: Eq. 8 blend of more copies averages out a single copy's block seams and misplaced highlights.
DEFAULT_REFS = 3

#: κ of :func:`.driver.calibrated_gain`: how far each copy's brightness moves from its sample's
#: toward the template's.  Chosen on the tuning materials (``scripts/eval_scene.py``, PSNR dB,
#: cylinder / sphere / plane): κ 0 → 1 → 0.75 gives pebbles 33.9/36.2/37.7 → 35.6/37.9/38.7 →
#: 35.5/37.8/38.8, plaster 30.3/32.1/35.9 → 35.7/37.8/36.5 → 35.3/38.4/37.8, rough plastic (glossy
#: templates) 29.3/32.4/22.2 → 28.1/33.2/26.3 → 28.7/33.8/27.5; measured against a ground truth rendered
#: with the carried albedo as it is, before its level was corrected (:data:`DEFAULT_CALIBRATION_LEVEL`).
DEFAULT_CALIBRATION = 0.75

#: What the calibration compares a sample's ``T_s / I_s`` with (:attr:`SynthesisOptions.calibration_level`).
#: Chosen on the tuning materials against a ground truth at the true material's albedo level
#: (``scripts/eval_scene.py``, PSNR dB, cylinder / sphere / plane, "absolute" → "median"): plaster,
#: whose recovered albedo is 9 % too bright (interreflection read as albedo), 31.2/31.0/31.9 →
#: 37.4/38.6/38.1 (its BTF 7.6 % too bright → 0.1 %); rough plastic 34.4/34.6/30.4 → 36.4/37.5/31.5;
#: pebbles 37.4/37.7/38.5 → 35.9/35.9/36.8 (whose ground truth, on the smoother synthesized
#: relief, is itself 1.5 % brighter than the material).  Targets met on 8 of the 9 scenes, against 5.
DEFAULT_CALIBRATION_LEVEL = "median"

#: λ_c of the colour term when an RGB albedo is given and ``block`` does not set it: the copies
#: of a texel then come from sample points of its colour at every setting, so scenes that blend
#: settings keep the colours (``scripts/eval_scene.py``: pebbles +1.6 to +3.2 dB over gray matching).
DEFAULT_COLOUR_WEIGHT = 1.0

#: Bound of a block copy's per-reference brightness gain (:attr:`SynthesisOptions.gain_max`).
#: 4 (the coherent method's bound on per-pixel ratios, which guards against dividing by a black
#: template pixel) clipped the gains of means, which have no such risk: on the glazed tiles a
#: reference 5° off the grazing mirror setting is 17 times darker than the target, and its clipped
#: copy left the mirror settings' images at 0.62 of the ground truth's brightness.  At 16 the
#: three tuning materials' BTFs are unchanged image for image (no gain of theirs reaches 4), and with
#: :data:`DEFAULT_PART_LEVEL` the tiles' plane gains 2.3 dB over the bound of 4
#: (``scripts/eval_scene.py``; a report material: the bound was chosen by the argument above and
#: checked to leave the tuning rows unchanged, not tuned on it).
DEFAULT_GAIN_MAX = 16.0

#: How each reference's copy gets its brightness (:attr:`SynthesisOptions.part_level`).  The
#: matching chooses blocks to fit the template's pattern, and the mean of what it chose is not its
#: sample's: over the glazed tiles' 576 images the copies' means missed their samples' means times
#: the gains by 10 % RMS, and multiplying such a copy by a gain that already carries the template's
#: change of brightness counts that change twice.  ``"sample"`` sets each copy's mean to its sample's mean
#: times the gain.  Chosen on the tuning materials (``scripts/eval_scene.py``, PSNR dB, cylinder /
#: sphere / plane, ``"copied"`` → ``"sample"``, same chains): rough plastic 36.39 / 37.49 / 31.52 →
#: 36.51 / 38.41 / 33.73, plaster 37.36 / 38.60 / 38.14 → 37.44 / 39.21 / 42.85, pebbles 35.94 / 35.90 /
#: 36.84 → 35.97 / 36.32 / 37.56; FLIP lower on all nine.
DEFAULT_PART_LEVEL = "sample"

#: Accepted values of the options that name a mode.
METHODS = ("blockcopy", "coherent")
LAYOUT_COPIES = ("own", "map", "off")
INTERPOLATIONS = ("eq8", "quadrilinear")
CALIBRATION_LEVELS = ("absolute", "median")
PART_LEVELS = ("copied", "sample")
RESAMPLINGS = ("nearest", "bilinear")
PIXEL_TYPES = ("half", "float")


@dataclass(frozen=True)
class SynthesisOptions:
    """The choices of one BTF synthesis, checked on construction.

    Every attribute is a keyword of :func:`.synthesize_btf`; invalid values
    raise :class:`mitsuba_btf.errors.InputError` naming the attribute
    (``refs: must be an integer >= 1, got 0``), which the CLI reports with
    the attribute's flag.

    Attributes
    ----------
    settings : str or array_like ``(N, 4)``, default ``"grid:5x12"``
        Target settings: ``"grid:5x12"`` (the paper's 3600), any
        ``"grid:NTxNP"``, ``"curet"``, a settings file, or an array of degrees
        ``(θ_v, φ_v, θ_l, φ_l)``.
    size : int or None, default None
        Output side in pixels (>= 8); the height field (and albedo) is
        resampled to it, heights scaled by the same factor (slopes, hence
        shading, kept).  None: the height field's own size.
    refs : int, default :data:`DEFAULT_REFS`
        ``M`` references per image, blended with Eq. 8 (the paper uses 1).
    seed : int, default 0
        Images depend on ``(seed, setting index)`` only.
    beta : float, default 1.0
        Eq. 6 weight of the light direction's distance against the view's (>= 0).
    gamma : float, default 8.0
        Eq. 8 coefficient, per radian (>= 0).
    isotropic : bool, default True
        Eq. 7 nearest references (rotation about the normal, reflection)
        instead of Eq. 6.  Ignored by ``method="coherent"`` (Eq. 6).
    interpolation : ``"eq8"`` | ``"quadrilinear"``, default ``"eq8"``
        How the references are weighted; quadrilinear needs samples on a
        full regular grid.
    method : ``"blockcopy"`` | ``"coherent"``, default ``"blockcopy"``
        The paper's template-guided block copy, or the coherent gather of
        :mod:`.coherent`: all settings read through one coordinate map, Eq. 6
        references, relit by template ratios (a BTF close to low rank).
    coords : ndarray ``(h, w, 2)`` or path-like, default None
        The geometry synthesis' source map, ``(row, col)`` per output texel
        (an array or the EXR of ``synth-height --coords-out``; the output's
        size).  ``coherent`` reads every setting through it (required);
        ``blockcopy`` anchors its blocks to it with weight ``coherence``.
    recovered : path-like, default None
        The recovery folder (or its ``recover.json``) of the samples: the
        exemplar ``coords`` point into (its crop and size map them onto the
        sample images), and the geometry the templates' lobe is fitted on
        (``template_gloss="auto"``).
    coherence : float, default 0.0
        ``blockcopy`` with ``coords``: λ of the pull of each block of an
        unrotated, rectified reference toward the sample point the map gives
        its centre (normalized-SSD units per pixel of displacement; >= 0).
        The images of all settings then copy the same sample points wherever
        the template allows it; 0 = the paper's free choice.
    layout_copy : ``"own"`` | ``"map"`` | ``"off"``, default ``"own"``
        ``blockcopy``: where the output texels lie on the sample images (the
        layout rule of :meth:`.driver.Synthesizer.layout_image`), each
        reference is read at the texel's own sample point and relit there by
        the per-pixel template ratio; the block copy supplies only the
        pixels the templates show the sample did not see lit, and the
        references are Eq. 6's (an Eq. 7 rotation would show other points).
        ``"own"``: at the samples' own layout, that is when the height field
        is the ``recovered`` folder's own (``height.exr``, its grid, no
        ``size``).  ``"map"``: there and wherever ``coords`` maps the output
        onto the samples (a synthesized layout).  ``"off"``: the paper's
        block copy everywhere.
    template_relief : ``"auto"`` or float, default ``"auto"``
        Under the layout rule: the height scale of the relief the templates
        render (its cast shadows; shading comes from the recovered normals
        where the recovery has them).  ``"auto"``: the scale among
        :data:`.layout.RELIEF_SCALES` under which the rule best predicts each
        sample from the others (:func:`.layout.choose_relief`).  A number
        (>= 0): that scale.
    relight : bool, default True
        Template-ratio relighting: ``coherent``, a per-pixel shading ratio per
        reference; ``blockcopy``, one brightness gain per reference
        (:func:`.driver.relight_gain`).  False: the images' pixels are the
        sample pixels themselves (the paper).
    calibration : float, default :data:`DEFAULT_CALIBRATION`
        ``blockcopy`` with ``relight``: ``κ`` in ``[0, 1]``, how far each
        reference's brightness moves from the sample's own toward the
        template's (:func:`.driver.calibrated_gain`); 0 = the brightness ratio
        alone.  Where the sample's brightness comes from relief the
        synthesized height field does not have (a highlight off facets it
        lacks), the copy follows the rendering of the relief it is for.
    calibration_level : ``"absolute"`` or ``"median"``, default :data:`DEFAULT_CALIBRATION_LEVEL`
        What :func:`.driver.calibrated_gain` compares ``T_s / I_s`` with.
        ``"median"``: the ratio's median over 24 of the samples spread through
        their list (:meth:`.driver.Synthesizer.template_level`), so only a
        sample's own deviation from the templates moves its copies and the BTF
        keeps the samples' level.  ``"absolute"``: 1, so the copies also take on
        any overall level difference between the templates and the samples
        (an albedo that the recovery read too bright or too dark).
    gain_max : float, default :data:`DEFAULT_GAIN_MAX`
        ``blockcopy`` with ``relight``: the bound of each reference's
        brightness gain and of its calibration factor (each within
        ``[1 / gain_max, gain_max]``; >= 1).  A reference a few degrees off
        a grazing mirror setting can be 15 times darker than the target,
        as its templates say; a smaller bound leaves that copy too dark.
    part_level : ``"copied"`` | ``"sample"``, default :data:`DEFAULT_PART_LEVEL`
        ``blockcopy`` with ``relight``: ``"copied"`` multiplies each
        reference's copy by its gain, so the copy keeps the mean of the
        blocks its matching chose; ``"sample"`` scales each copy so that its
        mean is its sample's mean times the gain (the matching places the
        pixels, the templates set the level).
    template_albedo : bool or None, default None
        Templates rendered with the albedo (luminance) instead of a constant.
        None: on whenever an albedo is given (off, scenes turn gray:
        ``scripts/eval_scene.py``).  True needs an albedo.
    template_gloss : ``"auto"``, bool, dict, GlossLobe or None, default ``"auto"``
        Templates with a specular lobe over the albedo, so that they show
        where highlights fall.  ``"auto"``: fitted to the samples on the
        ``recovered`` geometry (:func:`.gloss.fit_gloss_to_recovery`) when a
        recovery folder is given, the samples are rectified and the templates
        use the albedo; kept only where it explains the samples better than a
        matte surface.  True: the same, and an error where it cannot be
        fitted.  A dict or :class:`.gloss.GlossLobe`: that lobe.
        None/False: Lambertian templates (the paper's).
    template_spp : int, default 4
        Samples per pixel of the templates (>= 1); every second one carries
        the interreflection (:class:`.template.TemplateRenderer`).
    block : BlockCopyParams, dict or None, default None
        Block-copy tuning (:class:`.blockcopy.BlockCopyParams`).  A dict (or
        None) that leaves ``colour_weight`` out gets
        :data:`DEFAULT_COLOUR_WEIGHT` when the albedo and the samples are RGB
        (colour-aware matching), else 0.
    registered : bool, default False
        The height field was recovered from these samples on their pixel
        grid: unrotated references get a spatial term (no ``size`` then).
    periodic : bool or None, default None
        The sample images wrap at their borders.  None: true for rectified
        simulator captures.
    resample : ``"nearest"`` | ``"bilinear"``, default ``"nearest"``
        Interpolation of the Eq. 7 reference rotation.
    irradiance : bool, default False
        ``cos θ_lT / cos θ_lS`` scaling of the references (off in the paper).
    pixel_type : ``"half"`` | ``"float"``, default ``"half"``
        The BTF's stored pixels.
    """

    settings: object = "grid:%dx%d" % DEFAULT_GRID
    size: int | None = None
    refs: int = DEFAULT_REFS
    seed: int = 0
    beta: float = EQ8_BETA
    gamma: float = EQ8_GAMMA
    isotropic: bool = True
    interpolation: str = "eq8"
    method: str = "blockcopy"
    coords: object = None
    recovered: object = None
    coherence: float = 0.0
    layout_copy: str = "own"
    template_relief: object = "auto"
    relight: bool = True
    calibration: float = DEFAULT_CALIBRATION
    calibration_level: str = DEFAULT_CALIBRATION_LEVEL
    gain_max: float = DEFAULT_GAIN_MAX
    part_level: str = DEFAULT_PART_LEVEL
    template_albedo: bool | None = None
    template_gloss: object = "auto"
    template_spp: int = 4
    block: object = None
    registered: bool = False
    periodic: bool | None = None
    resample: str = "nearest"
    irradiance: bool = False
    pixel_type: str = "half"

    def __post_init__(self):
        check_options(self)
        if self.size is not None and self.method == "coherent":
            raise InputError(None, "coherent synthesis keeps the coordinate map's size: leave it out", param="size")
        if self.block is not None and not isinstance(self.block, dict):
            from .blockcopy import BlockCopyParams
            if not isinstance(self.block, BlockCopyParams):
                raise InputError(None, f"must be a BlockCopyParams, a dict or None, got {type(self.block).__name__}",
                                 param="block")
        if isinstance(self.block, dict):
            from .blockcopy import BlockCopyParams
            unknown = sorted(set(self.block) - {f.name for f in fields(BlockCopyParams)})
            if unknown:
                raise InputError(None, "unknown block-copy parameter(s) " + ", ".join(unknown), param="block")
        from .gloss import GlossLobe  # numpy only, as blockcopy
        if not (self.template_gloss in ("auto", True, False, None) or isinstance(self.template_gloss, (dict, GlossLobe))):
            raise InputError(None, f"must be 'auto', a bool or a lobe, got {self.template_gloss!r}",
                             param="template_gloss")
        if not isinstance(self.settings, (str, os.PathLike)):
            try:
                s = np.asarray(self.settings, dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError(None, "must be an (N, 4) array of degrees, got values that are not numbers",
                                 param="settings") from None
            if s.ndim != 2 or s.shape[1] != 4 or len(s) == 0:
                raise InputError(None, f"must be an (N, 4) array of degrees, got shape {s.shape}", param="settings")


def _integer(lo: int):
    def ok(v) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo
    return ok, f"an integer >= {lo}"


def _number(lo: float, hi: float = math.inf):
    def ok(v) -> bool:
        return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                and math.isfinite(float(v)) and lo <= float(v) <= hi)
    return ok, f"a number in [{lo:g}, {hi:g}]" if math.isfinite(hi) else f"a finite number >= {lo:g}"


def _one_of(choices: tuple):
    return (lambda v: v in choices), "one of " + ", ".join(repr(c) for c in choices)


def _flag(optional: bool = False):
    return (lambda v: isinstance(v, (bool, np.bool_)) or (optional and v is None)), \
        "True or False" + (" (or None: automatic)" if optional else "")


#: The check of each option that has a simple one: ``name: (predicate, what it must be)``.
CHECKS = {
    "refs": _integer(1),
    "seed": _integer(0),
    "template_spp": _integer(1),
    "beta": _number(0.0),
    "gamma": _number(0.0),
    "coherence": _number(0.0),
    "calibration": _number(0.0, 1.0),
    "gain_max": _number(1.0),
    "interpolation": _one_of(INTERPOLATIONS),
    "calibration_level": _one_of(CALIBRATION_LEVELS),
    "part_level": _one_of(PART_LEVELS),
    "method": _one_of(METHODS),
    "layout_copy": _one_of(LAYOUT_COPIES),
    "resample": _one_of(RESAMPLINGS),
    "pixel_type": _one_of(PIXEL_TYPES),
    "isotropic": _flag(),
    "relight": _flag(),
    "registered": _flag(),
    "irradiance": _flag(),
    "template_albedo": _flag(optional=True),
    "periodic": _flag(optional=True),
}


def check_options(obj) -> None:
    """Check the attributes of ``obj`` that :data:`CHECKS` knows; InputError naming the first bad one."""
    relief = getattr(obj, "template_relief", "auto")
    if relief != "auto" and not _number(0.0)[0](relief):
        raise InputError(None, f"must be 'auto' or a finite number >= 0, got {relief!r}", param="template_relief")
    for name, (ok, what) in CHECKS.items():
        if hasattr(obj, name) and not ok(getattr(obj, name)):
            raise InputError(None, f"must be {what}, got {getattr(obj, name)!r}", param=name)
    size = getattr(obj, "size", None)
    if size is not None and not (_integer(8)[0](size)):
        raise InputError(None, f"must be an integer >= 8 (pixels), got {size!r}", param="size")
