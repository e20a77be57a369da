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
cluster (``scheduler``), each with its own :class:`~.synthesizer.Synthesizer` (Mitsuba
template renderer and caches) built once.  They return images and the caller
alone writes them, so the BTF's index stays the one record of what is done,
and a killed caller leaves no writer behind (local workers also exit when
their parent disappears).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError, describe_differences
from ..execution import Executor, progress_bar
from ..io.atomic import check_output, exclusive_writer
from ..io.btf import BTF
from ..io.samples import SampleSet, load_sample_set
from .options import SynthesisOptions

from .config import SynthesisConfig
from .synthesizer import SynthesisJob

__all__ = ["synthesize_btf"]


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


def _existing_file(path) -> str | None:
    """Absolute path of ``path`` when it names an existing file, else None (arrays, odd names)."""
    if not isinstance(path, (str, os.PathLike)):
        return None
    try:
        return str(Path(path).resolve()) if Path(path).is_file() else None
    except OSError:  # e.g. a name too long for the file system
        return None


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
