"""The resolved configuration of one BTF synthesis (:class:`SynthesisConfig`).

:meth:`SynthesisConfig.resolve` turns the validated
:class:`~.options.SynthesisOptions` and the inputs (sample set, height
field, albedo, recovery folder, coordinate map) into everything a
:class:`~.synthesizer.Synthesizer` needs; :meth:`SynthesisConfig.describe`
is what the BTF header records and :meth:`SynthesisConfig.from_description`
reads it back (older headers' missing fields get their ``LEGACY_*`` values).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.images import read_image
from ..io.samples import SampleSet
from ..surface import load_albedo, load_height
from .blockcopy import BlockCopyParams
from .gloss import GlossLobe, fit_gloss_to_recovery
from .coherent import RATIO_MAX, check_coords, exemplar_to_sample_coords, identity_coords
from .options import DEFAULT_COLOUR_WEIGHT, SynthesisOptions, check_options

__all__ = ["SynthesisConfig", "REGISTERED_SPATIAL_WEIGHT", "LEGACY_GAIN_MAX", "LEGACY_PART_LEVEL"]

#: The gain bound and copy level of BTFs whose header has no ``gain_max`` / ``part_level`` (made
#: before the options existed).
LEGACY_GAIN_MAX = RATIO_MAX
LEGACY_PART_LEVEL = "copied"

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
            from .synthesizer import Synthesizer  # the choice renders templates of this very configuration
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


def _sha1(a: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(a, dtype=np.float32).tobytes()).hexdigest()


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
