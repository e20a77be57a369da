"""The whole chain, as a user meets it: ``mitsuba-btf demo`` and ``mitsuba-btf run``.

Stages (each writes into its own sub-folder of ``OUT`` and is recorded in
``OUT/pipeline.json``; a finished stage is not redone when the command is
run again, so an interrupted run resumes where it stopped):

==============  ==============================================================
``samples``     demo: a ground-truth capture of a built-in material (CUReT 205);
                run: the user's set (``samples.json``, a CUReT folder or a
                light-list photo set), imported and cropped to the material
``recover``     height + albedo from 4 automatically chosen images (Sec. 4)
``heightsynth``  a larger, tileable height field with the albedo carried along (Sec. 5),
                synthesized from the recovered height minus its polynomial trend
                (``--detrend``, a quadric by default)
``btf``         the BTF on a regular grid, from the real samples (Sec. 6)
``scenes``      Fig. 9 (bump vs BTF) and Fig. 10 (still life) rendered with it
``report``      figures and measurements in ``OUT/index.html`` with a BTF viewer
==============  ==============================================================
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, describe_differences
from .io.atomic import check_output, exclusive_writer
from .execution import default_workers
from .io.images import read_image, write_image
from .io.samples import load_sample_set
from .synthesis.options import DEFAULT_GRID
from .prepare import auto_crop, import_any, surface_plane_images, write_cropped

STAGES = ("samples", "recover", "heightsynth", "btf", "scenes", "report")


@dataclass
class PipelineConfig:
    """Options of a pipeline run (stored in ``pipeline.json``; a resumed run must match)."""

    material: str = "pebbles"
    capture_size: int = 128
    capture_spp: int = 16
    work_size: int = 128
    synth_size: int = 192
    grid: tuple = DEFAULT_GRID
    # mitsuba_btf.synthesis.DEFAULT_REFS (not imported here: the pipeline loads Mitsuba lazily; a
    # test checks that the two agree).
    refs: int = 3
    method: str = "blockcopy"
    workers: int = field(default_factory=lambda: default_workers())
    #: A Dask scheduler address: the ``btf`` stage's images are synthesized on its cluster (``workers`` unused).
    scheduler: str | None = None
    scene_spp: int = 32
    scene_width: int = 768  # the gallery is looked at: Fig. 9 768 x 480, Fig. 10 768 x 576, the preview 512²
    seed: int = 0
    crop: list | None = None
    detrend: int = 2
    demo: bool = False
    extra: dict = field(default_factory=dict)


class Pipeline:
    """Runs the stages into ``out`` (see the module doc)."""

    def __init__(self, out, cfg: PipelineConfig, source=None, progress: bool = True):
        self.out = Path(out)
        self.cfg = cfg
        self.source = None if source is None else Path(source)
        self.progress = progress
        if not cfg.demo and (self.source is None or not self.source.is_dir()):
            raise InputError(self.source, "sample folder not found")
        check_output(self.out, overwrite=True, folder=True, inputs=(self.source,))
        self.state_path = self.out / "pipeline.json"
        self.state = {"config": self._cfg_json(), "stages": {}}
        if self.state_path.is_file():
            old = json.loads(self.state_path.read_text())
            oc = old.get("config") or {}
            if "detrend" not in oc and "heightsynth" not in old.get("stages", {}):
                # A run folder whose config has no detrend entry and that has not synthesized heights
                # yet resumes with the current detrend default.
                old["config"] = oc = {**oc, "detrend": self.state["config"]["detrend"]}
            # Where the work runs changes speed, not results (the BTF is bit-identical for any count).
            diff = describe_differences(oc, self.state["config"], ignore=("workers", "scheduler"))
            if diff:
                raise InputError(self.state_path, f"was written with other options ({diff}); use a new OUT folder")
            self.state = old
            self.state["config"]["workers"] = self.cfg.workers
            self.state["config"]["scheduler"] = self.cfg.scheduler
        self._created = not self.out.exists()
        self.out.mkdir(parents=True, exist_ok=True)

    def _cfg_json(self) -> dict:
        d = asdict(self.cfg)
        d["grid"] = list(d["grid"])
        d["source"] = None if self.source is None else str(self.source.resolve())
        return json.loads(json.dumps(d))

    def _save(self) -> None:
        tmp = self.state_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.state, indent=1))
        os.replace(tmp, self.state_path)

    def done(self, stage: str) -> bool:
        return bool(self.state["stages"].get(stage, {}).get("done"))

    def run(self, until: str | None = None) -> dict:
        """Run every unfinished stage (up to and including ``until``); returns the summary (times, figures)."""
        if until is not None and until not in STAGES:
            raise ValueError(f"until must be one of {', '.join(STAGES)}, got {until!r}")
        stages = STAGES if until is None else STAGES[:STAGES.index(until) + 1]
        try:
            with exclusive_writer(self.out):  # a second run into the same OUT is refused
                self._run_stages(stages)
        except InputError:
            if self._created and not self.state["stages"]:
                shutil.rmtree(self.out, ignore_errors=True)  # bad input: leave nothing behind
            raise
        return self.summary()

    def _run_stages(self, stages) -> None:
        from tqdm import tqdm
        self._forget_damaged(stages)
        bar = tqdm(stages, desc="pipeline", unit="stage", disable=not self.progress)
        for stage in bar:
            bar.set_postfix_str(stage)
            if self.done(stage):
                continue
            t = time.perf_counter()
            info = getattr(self, f"stage_{stage}")() or {}
            info.update(done=True, time_s=round(time.perf_counter() - t, 2))
            self.state["stages"][stage] = info
            self._save()
        bar.close()

    def _forget_damaged(self, stages) -> None:
        """Mark the first finished stage whose outputs are damaged, and every later one, as not done.

        A re-run then redoes them (the BTF stage resumes: only its damaged
        images are made again) rather than serving damaged files as a
        finished run.
        """
        for stage in stages:
            if not self.done(stage):
                continue
            why = self.damaged(stage)
            if why is not None:
                print(f"pipeline: {self.out}: stage {stage} is redone: {why}", file=sys.stderr)
                for later in STAGES[STAGES.index(stage):]:
                    self.state["stages"].pop(later, None)
                self._save()
                return

    def damaged(self, stage: str) -> str | None:
        """Why a finished stage's outputs cannot be trusted (None: present and readable)."""
        try:
            if stage == "samples":
                load_sample_set(self.out / "samples")  # reads every image
            elif stage == "btf":
                from .io.btf import BTF
                c = BTF.open(self.btf_path).check()
                if c["damaged"] or c["missing"]:
                    bad = c["damaged"] or dict.fromkeys(c["missing"], "missing")
                    i, why = next(iter(bad.items()))
                    return f"{len(bad)} images damaged or missing (setting {i}: {why})"
            else:
                for f in self._outputs(stage):
                    if not f.is_file() or f.stat().st_size == 0:
                        return f"{f}: missing or empty"
                    if f.suffix in (".exr", ".png"):
                        read_image(f)
        except InputError as e:
            return str(e)
        return None

    def _outputs(self, stage: str) -> list:
        """The files a finished stage leaves (those later stages and the user read)."""
        o = self.out
        if stage == "recover":
            return [o / "recovered" / f for f in ("height.exr", "albedo.exr", "normals.exr", "recover.json")]
        if stage == "heightsynth":
            return [o / "heightsynth" / f for f in ("exemplar.exr", "height.exr", "albedo.exr", "coords.exr")]
        if stage == "scenes":
            return [o / "scenes" / f"{n}.{x}" for n in ("fig9", "fig10", "preview") for x in ("exr", "png")]
        if stage == "report":
            return [o / "index.html"] + sorted((o / "figures").glob("*.png"))
        return []

    def summary(self) -> dict:
        st = self.state["stages"]
        return {"times_s": {k: v.get("time_s") for k, v in st.items()},
                "total_s": round(sum(v.get("time_s", 0) for v in st.values()), 1),
                "figures": {k: v.get("figures", {}) for k, v in st.items() if v.get("figures")},
                "warnings": [f"{k}: {w}" for k, v in st.items() for w in v.get("warnings", [])]}

    # -- stages ------------------------------------------------------------------
    def stage_samples(self) -> dict:
        dst = self.out / "samples"
        if self.cfg.demo:
            from .directions import curet_conditions
            from .render.capture import capture
            if dst.exists():
                shutil.rmtree(dst)
            capture(self.cfg.material, dst, curet_conditions(), size=self.cfg.capture_size, seed=self.cfg.seed,
                    spp=self.cfg.capture_spp, progress=False, **self._execution())
            return {"images": 205, "material": self.cfg.material}
        s = import_any(self.source, self.out / "import")
        if len(s) < 3:  # recovery's minimum: refuse here, naming the user's folder, before writing the copy
            raise InputError(self.source, f"the pipeline needs at least 3 images (recovery), the set has {len(s)}")
        images, valid = surface_plane_images(s)
        box = self.cfg.crop or auto_crop(valid)
        write_cropped(s, images, box, dst)
        return {"images": len(s), "crop": list(box), "source": str(self.source), "rectified_input": s.rectified}

    def stage_recover(self) -> dict:
        from .recovery import recover_to_folder
        res = recover_to_folder(self.out / "samples", self.out / "recovered", images="auto",
                                size=self.cfg.work_size)
        fig = {"images_used": res.info.get("images")}
        truth = self.out / "samples" / "truth" / "normals.exr"
        if truth.is_file():
            from .surface import angular_error_deg
            n_true = read_image(truth)
            if n_true.shape[:2] != res.normals.shape[:2]:
                from skimage.transform import resize
                n_true = resize(n_true, res.normals.shape, order=1, anti_aliasing=True)
            fig["normal_error_deg"] = round(angular_error_deg(res.normals, n_true), 2)
        return {"figures": fig}

    def stage_heightsynth(self) -> dict:
        from .heightsynth import (MIN_SPREAD_SIZE, STATIONARY_DETAIL_SPREAD, detail_spread, polynomial_trend,
                                  synthesize_height, write_coords)
        h = read_image(self.out / "recovered" / "height.exr")
        a = read_image(self.out / "recovered" / "albedo.exr")
        # A recovered field carries the object's large-scale shape and the
        # drift of integrated normals; patches of it would be stitched into
        # creases, so only the mesostructure above that trend is synthesized.
        try:
            trend = polynomial_trend(h, self.cfg.detrend)
        except ValueError as e:
            raise InputError(self.out / "recovered" / "height.exr", str(e)) from None
        exemplar = (h - trend).astype(np.float32)
        res = synthesize_height(exemplar, self.cfg.synth_size, seed=self.cfg.seed, tileable=True, extra=[a])
        d = self.out / "heightsynth"
        d.mkdir(exist_ok=True)
        write_image(d / "exemplar.exr", exemplar)  # what was synthesized from (the report's Fig. 3)
        write_image(d / "height.exr", res.height)
        write_image(d / "albedo.exr", res.extra[0])
        write_coords(d / "coords.exr", res.coords)
        info = {"figures": {"synth_time_s": round(res.info["timings"]["total"], 2),
                            "trend_removed_std": round(float(trend.std()), 3)}}
        if min(exemplar.shape) < MIN_SPREAD_SIZE:
            return info
        spread = detail_spread(exemplar)
        info["figures"]["detail_spread"] = round(spread, 3)
        if spread > STATIONARY_DETAIL_SPREAD:
            info["warnings"] = [
                f"the recovered relief is not one stationary texture: its fine-detail roughness varies over the "
                f"sample by {spread:.2f} (std / mean over 4x4 tiles; uniform materials give <= "
                f"{STATIONARY_DETAIL_SPREAD}). The synthesized height field mixes its regions, so the BTF "
                f"describes an average of them; for a faithful one, crop the images to one material "
                f"(run --crop X,Y,W,H){self._uniform_crop_hint(exemplar)}"]
        return info

    def _uniform_crop_hint(self, exemplar: np.ndarray) -> str:
        """Where the most uniform square of 3/4 the exemplar's side lies, as a ``--crop`` of the samples' images.

        The crop is in the pixels of the surface-plane images the samples stage
        cropped (what ``run --crop`` takes), inside the box it used.
        """
        from .heightsynth import MIN_SPREAD_SIZE, STATIONARY_DETAIL_SPREAD, most_uniform_square
        box = self.state["stages"].get("samples", {}).get("crop")  # x, y, w, h, pixels
        side = 3 * min(exemplar.shape) // 4
        if box is None or side < MIN_SPREAD_SIZE:
            return ""
        r, c, spread = most_uniform_square(exemplar, side)
        if spread > STATIONARY_DETAIL_SPREAD:
            return f"; no square of 3/4 its side is uniform either (the best: {spread:.2f})"
        # Recovery resized the box to the exemplar rounding each side on its own: one scale per axis.
        sx, sy = box[2] / exemplar.shape[1], box[3] / exemplar.shape[0]
        w = int(side * min(sx, sy))
        x = min(round(box[0] + c * sx), box[0] + box[2] - w)
        y = min(round(box[1] + r * sy), box[1] + box[3] - w)
        return f"; the most uniform square of 3/4 its side is --crop {x},{y},{w},{w} ({spread:.2f})"

    def _execution(self) -> dict:
        """Where the capture and BTF stages run their images (:class:`mitsuba_btf.execution.Executor`)."""
        return {"workers": 1, "scheduler": self.cfg.scheduler} if self.cfg.scheduler else {"workers": self.cfg.workers}

    def btf_arguments(self) -> dict:
        """The keyword arguments of :func:`mitsuba_btf.synthesis.synthesize_btf` this run's ``btf`` stage uses.

        One source for them: the stage calls it, and evaluations (``scripts/eval_scene.py``)
        synthesize variants of a run's BTF from it with a few options changed.
        """
        g = self.cfg.grid
        hs = self.out / "heightsynth"
        return dict(samples=self.out / "samples", height=hs / "height.exr", albedo=hs / "albedo.exr",
                    settings=f"grid:{g[0]}x{g[1]}", refs=self.cfg.refs, resume=True, **self._execution(),
                    seed=self.cfg.seed, progress=self.progress, height_source=str(hs / "height.exr"),
                    method=self.cfg.method, coords=hs / "coords.exr", recovered=self.out / "recovered")

    def stage_btf(self) -> dict:
        from .synthesis import synthesize_btf
        btf = synthesize_btf(out=self.btf_path, **self.btf_arguments())
        btf.update_meta(material=self.cfg.material if self.cfg.demo else str(self.source))
        return {"settings": len(btf)}

    @property
    def btf_path(self) -> Path:
        return self.out / "material.btf"

    def stage_scenes(self) -> dict:
        from .render.scene import render_scene
        from .scene_assets import prepare_assets, scenes_dir
        assets = self.out / "assets"
        prepare_assets(assets, {"material": self.btf_path}, materials=(), progress=False)
        w = self.cfg.scene_width
        common = {"assets": str(assets.resolve()), "spp": str(self.cfg.scene_spp)}
        b = str((assets / "material.btf").resolve())
        jobs = {  # Mitsuba refuses parameters a scene does not declare: each gets its own
            "fig9": ("fig9_cylinder.xml", {"width": str(w), "height": str(w * 5 // 8), "material": "material"}),
            "fig10": ("fig10_still_life.xml", {"width": str(w), "height": str(w * 3 // 4),
                                               "torus_btf": b, "vase_btf": b, "cylinder_btf": b}),
            "preview": ("preview_sphere.xml", {"width": str(w * 2 // 3), "height": str(w * 2 // 3),
                                               "material": "material"}),
        }
        out = {}
        for name, (xml, d) in jobs.items():
            t = time.perf_counter()
            render_scene(scenes_dir() / xml, self.out / "scenes" / f"{name}.exr", defines={**common, **d},
                         progress=False, denoise=True)
            out[f"{name}_s"] = round(time.perf_counter() - t, 1)
        return {"figures": out}

    def stage_report(self) -> dict:
        from .report.figures import build_report
        return build_report(self)
