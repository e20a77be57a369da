"""``mitsuba-btf`` command line: thin wrappers over the package's functions.

Bad input prints one line ``mitsuba-btf: error: FILE: problem`` and exits 2.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from .errors import InputError
from .heightsynth.detrend import MAX_DETREND_ORDER
from .execution import SCHEDULER_ENV, default_scheduler, default_workers
from .synthesis.options import DEFAULT_GRID, LAYOUT_COPIES, METHODS

#: The BTF grid of ``synthesize``, ``run`` and ``demo``, as ``--grid`` spells it.
_DEFAULT_GRID = "%dx%d" % DEFAULT_GRID


class _Parser(argparse.ArgumentParser):
    """argparse with the package's error format: one line ``PROG: error: argument --x: problem``, exit 2.

    argparse's own prints the usage first; a usage error here reads like every
    other bad input (``--help`` shows the usage).
    """

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _number(kind: type, lo: float | None = None, hi: float | None = None):
    """An argparse ``type`` for a finite ``kind`` (int or float) in ``[lo, hi]``.

    Bounds keep values that would only fail deep inside a library (a negative
    sample count, a 10^9-pixel side) at the command line, named by argument.
    """
    what = "an integer" if kind is int else "a number"
    span = (f"between {lo:g} and {hi:g}" if lo is not None and hi is not None
            else f">= {lo:g}" if lo is not None else f"<= {hi:g}")

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {span}, got {text}")
        return v
    parse.__name__ = kind.__name__
    return parse


#: The bounded numbers of the command line (one definition each, shared by the sub-commands).
SEED = _number(int, 0, 2 ** 32 - 1)
SPP = _number(int, 1, 1 << 16)
WORKERS = _number(int, 1, 512)
SIDE = _number(int, 8, 16384)  # image and height-field sides, pixels
DETREND = _number(int, 0, MAX_DETREND_ORDER)
FRACTION = _number(float, 0.0, 1.0)


#: Library parameters whose command-line flag is not ``--`` + the name with dashes.
FLAGS = {"btfs": "--btf", "overwrite": "--force", "settings": "--settings"}


def _relief(text: str):
    """``--template-relief``: ``auto`` or a finite number >= 0."""
    if text == "auto":
        return text
    return _number(float, 0.0, 1e6)(text)


def flag(param: str) -> str:
    """The command-line flag of a library parameter named in an :class:`InputError`."""
    return FLAGS.get(param, "--" + param.replace("_", "-"))


def _add_execution(s) -> None:
    """``--workers`` and ``--scheduler``: where a command's images are made (:mod:`mitsuba_btf.execution`)."""
    s.add_argument("--workers", type=WORKERS, default=None,
                   help="local worker processes (default: one per core; not with --scheduler; given, it "
                        f"overrides ${SCHEDULER_ENV})")
    s.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help=f"run the images on this Dask scheduler's workers, e.g. tcp://host:8786 (default: "
                        f"${SCHEDULER_ENV} when set; needs pip install 'mitsuba-btf[dask]')")


def _execution(args) -> dict:
    """The ``workers``/``scheduler`` keyword arguments of a command.

    ``--scheduler`` first; else an explicit ``--workers`` (local processes, whatever the
    environment says); else ``$MITSUBA_BTF_SCHEDULER``; else one local process per core.
    """
    if args.scheduler:
        if args.workers is not None:
            raise InputError(None, "applies to local processes; with --scheduler the cluster's workers run the "
                                   "images", param="workers")
        return {"workers": 1, "scheduler": args.scheduler}
    if args.workers is not None:
        return {"workers": args.workers}
    env = default_scheduler()
    return {"workers": 1, "scheduler": env} if env else {"workers": default_workers()}


def _cmd_info(args) -> int:
    if args.file:
        from .io import btf_info
        d = btf_info(args.file, verify=args.verify)
        print(json.dumps(d, indent=1))
        bad = d.get("images_damaged") or {}
        if bad:  # the summary is printed, and the exit status says the BTF cannot be served
            i, why = next(iter(bad.items()))
            raise InputError(args.file, f"{len(bad)} damaged images (first: setting {i}, {why}); "
                                        f"a resumed synthesis redoes them")
        return 0
    from . import info
    d = info()
    print(f"variant:   {d['variant']}  ({d['reason']})")
    print(f"libLLVM:   {d['libllvm'] or 'none'}" + (f" (version {d['libllvm_version']})" if d["libllvm_version"] else ""))
    for w in d["warnings"]:
        print(f"warning:   {w}")
    print(f"mitsuba {d['mitsuba']}, drjit {d['drjit']}, numpy {d['numpy']}, python {d['python']}")
    return 0


def _cmd_validate(args) -> int:
    from .io.samples import SAMPLES_JSON, detect_layout, light_list_problems, load_sample_set
    folder = Path(args.folder)
    if not (folder / SAMPLES_JSON).is_file() and detect_layout(folder) == "lights":
        # A photo folder not yet imported: every problem that would stop the import, one per line.
        problems = light_list_problems(folder, args.lights)
        for p in problems:
            print(f"mitsuba-btf: error: {p.message()}", file=sys.stderr)
        if problems:
            return 2
        print(f"{folder}: a light-list photo folder that imports: mitsuba-btf import lights {folder} --out SET")
        return 0
    s = load_sample_set(args.folder)
    if args.min_images:
        s.require(args.min_images, "this check")
    shape = s.image(0).shape
    print(f"{s.root}: {len(s)} images, {shape[1]}x{shape[0]}{'x3' if len(shape) == 3 else ''}, "
          f"{'rectified' if s.rectified else 'view-plane'}, encoding {s.encoding}"
          + (f", mask {s.mask_file.name}" if s.mask_file else "") + ": OK")
    return 0


def _cmd_import(args) -> int:
    from .io.samples import import_curet, import_light_list, load_sample_set
    if args.layout == "curet":
        if args.encoding is not None:
            raise InputError(None, "applies to the lights layout (CUReT's bitmaps are sRGB)", param="encoding")
        out = import_curet(args.folder, args.out)
    else:
        out = import_light_list(args.folder, args.lights, args.out, encoding=args.encoding or "linear")
    s = load_sample_set(out, check_images=False)  # the importer has read every image
    print(f"wrote {out / 'samples.json'}: {len(s)} images")
    return 0


def _cmd_capture(args) -> int:
    from .io.settings import resolve_settings
    from .materials import MATERIALS
    from .render.capture import capture
    if args.material not in MATERIALS:
        raise InputError(None, f"unknown material {args.material!r}; choose one of {', '.join(sorted(MATERIALS))}")
    settings = resolve_settings(args.conditions)
    from .surface import load_albedo, load_height
    height = load_height(args.height) if args.height else None
    if args.albedo is not None and height is None:
        raise InputError(args.albedo, "--albedo needs --height")
    albedo = load_albedo(args.albedo, height.shape) if args.albedo else None
    from .render.capture import material_with
    material = args.material if height is None else material_with(args.material, height, albedo, args.seed)
    out = capture(material, args.out, settings, size=args.size, seed=args.seed,
                  rectified=not args.unrectified, spp=args.spp,
                  preview=args.preview, overwrite=args.force, progress=not args.quiet, **_execution(args))
    print(f"wrote {out}: {len(settings)} images" + (f", contact sheet {out / 'contact_sheet.png'}" if args.preview else ""))
    return 0


def _parse_ints(text: str, n: int | None, what: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",")]
    except ValueError:
        raise InputError(None, f"{what}: expected comma-separated integers, got {text!r}") from None
    if n is not None and len(vals) != n:
        raise InputError(None, f"{what}: expected {n} integers, got {len(vals)}")
    return vals


def _cmd_recover(args) -> int:
    from .recovery import HFSParams, recover_to_folder
    images = args.images
    if images not in ("auto", "all"):
        images = _parse_ints(images, None, "--images")
    crop = _parse_ints(args.crop, 4, "--crop") if args.crop else None
    params = None
    if args.footprint is not None:
        try:
            params = HFSParams(footprint=args.footprint)
        except ValueError as e:
            raise InputError(None, f"--footprint: {e}") from None
    res = recover_to_folder(args.samples, args.out, images=images, method=args.method, size=args.size, crop=crop,
                            params=params, gloss={"auto": "auto", "on": True, "off": False}[args.gloss])
    print(f"wrote {args.out}: height.exr, albedo.exr, normals.exr, recover.json "
          f"(images {res.info.get('images')}, {res.info.get('time_s', 0):.2f} s)")
    return 0


def _cmd_synth_height(args) -> int:
    from .heightsynth import synthesize_height, write_coords
    from .io.images import write_image
    if (args.albedo is None) != (args.albedo_out is None):
        raise InputError(args.albedo or args.albedo_out, "--albedo and --albedo-out go together")
    from .surface import load_albedo, load_height
    h = load_height(args.height)
    extra = [load_albedo(args.albedo, h.shape)] if args.albedo else None
    if args.detrend is not None:
        _check_detrend(args.detrend, h.shape)
    from .io.atomic import check_output
    for path in (args.out, args.albedo_out, args.coords_out):
        if path:
            if not str(path).lower().endswith(".exr"):
                raise InputError(path, "outputs are OpenEXR files: give a name ending in .exr")
            check_output(path, overwrite=True)  # before the work, so a bad path leaves nothing written
    try:
        res = synthesize_height(h, args.size, seed=args.seed, tileable=args.tileable, extra=extra,
                                detrend=args.detrend)
    except ValueError as e:
        raise InputError(args.height, str(e)) from None
    write_image(args.out, res.height)
    if args.albedo_out:
        write_image(args.albedo_out, res.extra[0])
    if args.coords_out:
        write_coords(args.coords_out, res.coords)
    print(f"wrote {args.out} ({args.size}x{args.size}, {res.info.get('timings', {}).get('total', 0):.2f} s)")
    return 0


#: The ``synthesize`` flags that set a :class:`~mitsuba_btf.synthesis.SynthesisOptions` field:
#: ``(argparse dest, option, flag value -> option value or None)``.  A flag left at None keeps the
#: option's default, so the defaults live in ``SynthesisOptions`` alone.
_SYNTHESIS_FLAGS = (
    ("size", "size", None), ("refs", "refs", None), ("seed", "seed", None),
    ("anisotropic", "isotropic", lambda v: not v), ("template_albedo", "template_albedo", None),
    ("method", "method", None), ("coords", "coords", None), ("recovered", "recovered", None),
    ("no_relight", "relight", lambda v: not v),
    ("no_template_gloss", "template_gloss", lambda v: None if v else "auto"),
    ("coherence", "coherence", None), ("calibration", "calibration", None),
    ("calibration_level", "calibration_level", None), ("gain_max", "gain_max", None),
    ("part_level", "part_level", None), ("layout_copy", "layout_copy", None),
    ("template_relief", "template_relief", None), ("registered", "registered", None),
)


def synthesis_options(args) -> dict:
    """The :class:`~mitsuba_btf.synthesis.SynthesisOptions` values the ``synthesize`` flags give."""
    return {opt: (v if to is None else to(v)) for dest, opt, to in _SYNTHESIS_FLAGS
            if (v := getattr(args, dest)) is not None}


def _cmd_synthesize(args) -> int:
    from .synthesis import synthesize_btf
    chosen = [x for x in (args.grid, args.conditions, args.settings) if x]
    if len(chosen) > 1:
        raise InputError(None, "give at most one of --grid, --conditions, --settings")
    if args.grid:
        settings = f"grid:{args.grid}"
    elif args.conditions:
        settings = args.conditions
    elif args.settings:
        settings = args.settings
    else:
        settings = f"grid:{_DEFAULT_GRID}"
    btf = synthesize_btf(args.samples, args.height, args.out, albedo=args.albedo, settings=settings,
                         **_execution(args), resume=args.resume, progress=not args.quiet, **synthesis_options(args))
    print(f"wrote {args.out}: {len(btf)} settings, {btf.shape[1]}x{btf.shape[0]}")
    return 0


def _pipeline(args, demo: bool) -> int:
    import time
    from .directions import parse_grid
    from .pipeline import Pipeline, PipelineConfig
    try:
        grid = parse_grid(args.grid)
    except ValueError as e:
        raise InputError(None, str(e)) from None
    ex = _execution(args)
    cfg = PipelineConfig(grid=grid, workers=ex["workers"], scheduler=ex.get("scheduler"), demo=demo,
                         method=args.method, detrend=args.detrend)
    if demo:
        from .materials import MATERIALS
        if args.material not in MATERIALS:
            raise InputError(None, f"unknown material {args.material!r}; choose one of {', '.join(sorted(MATERIALS))}")
        cfg.material = args.material
    else:
        cfg.crop = _parse_ints(args.crop, 4, "--crop") if args.crop else None
        if args.size is not None:
            cfg.work_size = args.size
            cfg.synth_size = max(args.size, int(args.size * 1.5) // 4 * 4)
    _check_detrend(cfg.detrend, (cfg.work_size, cfg.work_size))  # before any stage runs
    t = time.perf_counter()
    p = Pipeline(args.out, cfg, source=None if demo else args.samples, progress=not args.quiet)
    summary = p.run()
    print(f"\n{'demo' if demo else 'run'}: all stages {summary['total_s']:.1f} s "
          f"({', '.join(f'{k} {v:.1f} s' for k, v in summary['times_s'].items())}); "
          f"this invocation {time.perf_counter() - t:.1f} s")
    for stage, figs in summary["figures"].items():
        print(f"  {stage}: " + ", ".join(f"{k} = {v}" for k, v in figs.items()))
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(f"report: {Path(args.out) / 'index.html'}")
    return 0


def _check_detrend(order: int, shape) -> None:
    from .heightsynth import check_detrend
    try:
        check_detrend(order, shape)
    except ValueError as e:
        raise InputError(None, str(e), param="detrend") from None


DETREND_HELP = ("before height synthesis, subtract the recovered height's least-squares polynomial surface of "
                "this degree: the large-scale shape of a curved object and the drift of integrated normals "
                "(default 2, a quadric; 0: only the mean)")


def _cmd_demo(args) -> int:
    return _pipeline(args, demo=True)


def _cmd_run(args) -> int:
    return _pipeline(args, demo=False)


def _cmd_compress(args) -> int:
    from .compress import compress_btf
    from .io.btf import BTF
    b = compress_btf(BTF.open(args.src), args.dst, args.components, progress=not args.quiet, per_view=args.per_view)
    c = b.meta["compression"]
    size = sum(f.stat().st_size for f in Path(args.dst).iterdir())
    print(f"wrote {args.dst}: {c['components']} components, {c['variance_kept']:.4%} of the variance, "
          f"{size / 2**20:.1f} MiB")
    return 0


def _cmd_calibrate(args) -> int:
    from .compress import calibrate_btf, read_brdf_table
    from .io.btf import BTF
    ts, tv = read_brdf_table(args.brdf)
    calibrate_btf(BTF.open(args.src), ts, tv, args.dst, progress=not args.quiet)
    print(f"wrote {args.dst}")
    return 0


def _cmd_render(args) -> int:
    if args.variant:
        from . import set_variant
        try:
            set_variant(args.variant)
        except (ValueError, RuntimeError) as e:
            raise InputError(None, str(e)) from None
    defines = {}
    for d in args.define or []:
        if "=" not in d:
            raise InputError(None, f"-D expects name=value, got {d!r}")
        k, v = d.split("=", 1)
        defines[k] = v
    if not Path(args.out).suffix.lower() == ".exr":
        raise InputError(args.out, "output must end in .exr (a .png preview is written beside it)")
    from .render.scene import render_scene
    render_scene(args.scene, args.out, args.spp, defines, progress=not args.quiet, denoise=args.denoise)
    print(f"wrote {args.out} and {Path(args.out).with_suffix('.png')}")
    return 0


def _cmd_scene_assets(args) -> int:
    from .scene_assets import prepare_assets
    btfs = {}
    for b in args.btf or []:
        if "=" not in b:
            raise InputError(None, f"--btf expects material=PATH, got {b!r}")
        k, v = b.split("=", 1)
        btfs[k] = v
    out = prepare_assets(args.folder, btfs, size=args.size, progress=not args.quiet)
    print(f"wrote scene assets to {args.folder}: {', '.join(sorted(out))}")
    for k, v in btfs.items():
        if not (Path(args.folder) / f"{k}_height.exr").exists():
            print(f"warning: {v}: the BTF names no height-field file that exists (its metadata's height_file), "
                  f"so {k}_height.exr is not written and fig9_cylinder.xml cannot use material={k}",
                  file=sys.stderr)
    return 0


def _cmd_pack(args) -> int:
    from .io.btf import BTF
    out = BTF.open(args.btf).pack(progress=not args.quiet)
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB): loads memory-mapped instead of decoding each image")
    return 0


def _cmd_ubo(args) -> int:
    from .io.btf import BTF
    from .io.ubo import export_ubo_zip, import_ubo2014, import_ubo_zip
    if args.direction == "import":
        if args.exposure is not None:
            raise InputError(None, "applies to ubo export only (imported values are stored unscaled)",
                             param="exposure")
        if str(args.src).lower().endswith(".btf") and Path(args.src).is_file():
            for name in ("workers", "scheduler", "resume"):
                if getattr(args, name) not in (None, False):  # not silently ignored
                    raise InputError(None, "applies to UBO2003/ATRIUM zips; a UBO2014 file is read in this process "
                                           "(btf-extractor)", param=name)
            b = import_ubo2014(args.src, args.dst, progress=not args.quiet)
        else:
            b = import_ubo_zip(args.src, args.dst, progress=not args.quiet, resume=args.resume, **_execution(args))
        print(f"wrote {args.dst}: {len(b)} settings, {b.shape[1]}x{b.shape[0]}")
    else:
        export_ubo_zip(BTF.open(args.src), args.dst, progress=not args.quiet,
                       exposure=1.0 if args.exposure is None else args.exposure, **_execution(args))
        print(f"wrote {args.dst}: 6561 images (81 x 81 UBO directions)")
    return 0


def _parser_info(sub) -> None:
    """The ``info`` command's arguments."""
    s = sub.add_parser("info", help="variant, libLLVM and versions (or describe a BTF file)")
    s.add_argument("file", nargs="?", help="a BTF file to describe (its images are checked against index.jsonl)")
    s.add_argument("--verify", action="store_true",
                   help="check every image's checksum, not only its size (reads the whole BTF)")
    s.set_defaults(fn=_cmd_info)


def _parser_validate(sub) -> None:
    """The ``validate`` command's arguments."""
    s = sub.add_parser("validate", help="check a sample set folder (or a light-list photo folder, one problem a line)")
    s.add_argument("folder")
    s.add_argument("--min-images", type=_number(int, 0, 10 ** 6), default=0, help="fail unless the set has at least this many images")
    s.add_argument("--lights", help="a photo folder's light list (default: lights.txt here or in the parent)")
    s.set_defaults(fn=_cmd_validate)


def _parser_import(sub) -> None:
    """The ``import`` command's arguments."""
    s = sub.add_parser("import", help="write samples.json for a CUReT folder or a light-list photo set")
    s.add_argument("layout", choices=["curet", "lights"])
    s.add_argument("folder")
    s.add_argument("--out", help="folder for samples.json (default: the input folder)")
    s.add_argument("--lights", help="light list file (default: lights.txt here or in the parent)")
    s.add_argument("--encoding", choices=["linear", "srgb"], default=None,
                   help="lights layout: how 8/16-bit pixel values relate to radiance (default linear: on a "
                        "matte sphere's photos, photometric stereo fits linear values best; srgb decodes the "
                        "sRGB curve)")
    s.set_defaults(fn=_cmd_import)


def _parser_capture(sub) -> None:
    """The ``capture`` command's arguments."""
    s = sub.add_parser("capture", help="render a ground-truth sample set of a built-in material")
    s.add_argument("material")
    s.add_argument("out")
    s.add_argument("--conditions", default="curet", help="curet | curet92 | grid:NTxNP | FILE (default curet)")
    s.add_argument("--size", type=SIDE, default=256, help="patch side in pixels (default 256)")
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--spp", type=SPP, default=32, help="samples per pixel (default 32)")
    s.add_argument("--unrectified", action="store_true", help="write view-plane (foreshortened) images")
    s.add_argument("--height", help="render this height field (EXR, pixel units) instead of the generator's")
    s.add_argument("--albedo", help="albedo map for --height")
    s.add_argument("--preview", action="store_true", help="also write contact_sheet.png of ~12 settings")
    s.add_argument("--force", action="store_true", help="replace OUT if it exists")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_execution(s)
    s.set_defaults(fn=_cmd_capture)


def _parser_recover(sub) -> None:
    """The ``recover`` command's arguments."""
    s = sub.add_parser("recover", help="height field and albedo from a few images (paper Sec. 4)")
    s.add_argument("samples")
    s.add_argument("out")
    s.add_argument("--images", default="auto", help="auto | all | i,j,k,l (indices into samples.json)")
    s.add_argument("--method", default="hfs", choices=["hfs", "hfs-basic", "ps", "ps-robust"])
    s.add_argument("--size", type=SIDE, help="work at this size (square, pixels)")
    s.add_argument("--crop", help="x,y,w,h crop of the (rectified) images, pixels")
    s.add_argument("--footprint", type=_number(float, 0.0, 0.5),
                   help="hfs: side weight a of the pixel-footprint kernel [a, 1-2a, a] (default 1/8: box pixels "
                        "over a surface interpolated between texels; 0: point samples, as the paper)")
    s.add_argument("--gloss", choices=("auto", "on", "off"), default="auto",
                   help="hfs: fit a global glossy lobe with the heights (on), not (off, the paper's Lambertian "
                        "model), or keep whichever predicts held-out images of the set better (default auto)")
    s.set_defaults(fn=_cmd_recover)


def _parser_synth_height(sub) -> None:
    """The ``synth-height`` command's arguments."""
    s = sub.add_parser("synth-height", help="synthesize a new, larger height field (paper Sec. 5)")
    s.add_argument("height")
    s.add_argument("out")
    s.add_argument("--size", type=SIDE, default=512)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--tileable", action="store_true", help="output wraps at its borders")
    s.add_argument("--albedo", help="albedo map synthesized with the same coordinate map")
    s.add_argument("--albedo-out", help="where to write the synthesized albedo")
    s.add_argument("--coords-out", help="EXR of source (row, col) per output texel")
    s.add_argument("--detrend", type=DETREND, metavar="ORDER",
                   help="first subtract the least-squares polynomial surface of this degree (2: a quadric), "
                        "e.g. the shape of a curved object in a recovered height field (default: none)")
    s.set_defaults(fn=_cmd_synth_height)


def _parser_synthesize(sub) -> None:
    """The ``synthesize`` command's arguments."""
    s = sub.add_parser("synthesize", help="synthesize a BTF from a sample set and a height field (paper Sec. 6)")
    s.add_argument("samples")
    s.add_argument("--height", required=True, help="height field EXR (pixel units), recovered or synthesized")
    s.add_argument("--albedo", help="albedo EXR for the templates")
    s.add_argument("out", help="BTF folder to write")
    s.add_argument("--grid", help=f"NTxNP per hemisphere (default {_DEFAULT_GRID}: the paper's 3600 settings)")
    s.add_argument("--conditions", help="curet | curet92")
    s.add_argument("--settings", help="settings file")
    s.add_argument("--size", type=SIDE, help="output side in pixels (default: the height field's)")
    s.add_argument("--refs", type=_number(int, 1, 64), default=None,
                   help="M references blended by Eq. 8 (default: mitsuba_btf.synthesis.DEFAULT_REFS, as run and demo "
                        "use; the paper's is 1)")
    _add_execution(s)
    s.add_argument("--seed", type=SEED, default=None, help="seed of every random choice (default: SynthesisOptions')")
    s.add_argument("--anisotropic", action="store_true", help="Eq. 6 instead of the isotropic Eq. 7")
    s.add_argument("--template-albedo", dest="template_albedo", action="store_true", default=None,
                   help="render templates with the albedo (the default whenever --albedo is given)")
    s.add_argument("--no-template-albedo", dest="template_albedo", action="store_false",
                   help="gray templates even with --albedo (the paper's)")
    s.add_argument("--method", choices=METHODS, default=None,
                   help="blockcopy: the paper's template-guided block copy (default); coherent: every setting "
                        "read through one coordinate map (needs --coords; compresses well)")
    s.add_argument("--coords", help="EXR of synth-height --coords-out: coherent reads through it, blockcopy anchors "
                                    "its blocks to it (--coherence)")
    s.add_argument("--recovered", help="recovery folder of the samples: the coords point into it (its crop and "
                                       "size), and the templates' specular lobe is fitted on its geometry")
    s.add_argument("--no-template-gloss", action="store_true",
                   help="Lambertian templates even when --recovered shows a glossy material (the paper's)")
    s.add_argument("--calibration", type=FRACTION, default=None, metavar="K",
                   help="0..1: how far each copied reference's brightness moves from its sample's own toward "
                        "the template's (default: mitsuba_btf.synthesis.DEFAULT_CALIBRATION; 0: the samples' own "
                        "levels, relit by the templates' brightness ratio)")
    s.add_argument("--calibration-level", default=None, metavar="absolute|median",
                   help="what the calibration compares each sample's template/sample brightness ratio with: "
                        "'absolute' (1: the copies take on the templates' overall level) or 'median' (its median "
                        "over the samples: the BTF keeps the samples' level); default: SynthesisOptions'")
    s.add_argument("--gain-max", type=_number(float, 1.0, 1e6), default=None, metavar="G",
                   help="bound of each copied reference's brightness gain, within [1/G, G] (default: "
                        "SynthesisOptions')")
    s.add_argument("--part-level", default=None, metavar="copied|sample",
                   help="'copied': each reference's copy times its gain; 'sample': each copy scaled to its "
                        "sample's mean times the gain (default: SynthesisOptions')")
    s.add_argument("--coherence", type=_number(float, 0.0, 1e6), default=None, metavar="W",
                   help="blockcopy with --coords: weight of the pull of each block toward the sample point the "
                        "coordinate map gives it, so all settings copy the same points (0 = off)")
    s.add_argument("--no-relight", action="store_true",
                   help="no template-ratio relighting: pixels are the samples' own (the paper; coherent: exactly "
                        "low rank, but each setting keeps its nearest samples' lighting)")
    s.add_argument("--layout-copy", choices=LAYOUT_COPIES, default=None,
                   help="blockcopy: where texels lie on the sample images, read each at its own sample point, "
                        "relit per pixel: 'own' (default) at the samples' own layout (--height is --recovered's "
                        "height.exr), 'map' also through --coords, 'off' the paper's block copy everywhere")
    s.add_argument("--template-relief", type=_relief, default=None, metavar="auto|S",
                   help="with the layout rule: height scale of the relief the templates cast shadows with "
                        "(default auto: the scale that best predicts each sample from the others)")
    s.add_argument("--registered", action="store_true",
                   help="the height field was recovered from these samples on their grid: unrotated references "
                        "get a spatial term (no --size then)")
    s.add_argument("--resume", action="store_true", help="continue an interrupted run")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_synthesize)


def _parser_demo(sub) -> None:
    """The ``demo`` command's arguments."""
    s = sub.add_parser("demo", help="the whole chain on a built-in material, with a report (OUT/index.html)")
    s.add_argument("out", nargs="?", default="demo_out")
    s.add_argument("--material", default="pebbles")
    s.add_argument("--grid", default=_DEFAULT_GRID, help=f"BTF grid NTxNP per hemisphere (default {_DEFAULT_GRID})")
    s.add_argument("--method", choices=METHODS, default=METHODS[0],
                   help="BTF synthesis method (see `synthesize --help`)")
    s.add_argument("--detrend", type=DETREND, default=2, metavar="ORDER", help=DETREND_HELP)
    _add_execution(s)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_demo)


def _parser_run(sub) -> None:
    """The ``run`` command's arguments."""
    s = sub.add_parser("run", help="the whole chain on your own sample set (resumable), with a report")
    s.add_argument("samples", help="samples.json folder, CUReT folder or light-list photo folder")
    s.add_argument("out")
    s.add_argument("--grid", default=_DEFAULT_GRID, help=f"BTF grid NTxNP per hemisphere (default {_DEFAULT_GRID})")
    s.add_argument("--method", choices=METHODS, default=METHODS[0],
                   help="BTF synthesis method (see `synthesize --help`)")
    s.add_argument("--size", type=_number(int, 16, 16384), help="working size of the recovered height field (pixels)")
    s.add_argument("--crop", help="x,y,w,h of the material in the images (default: largest square in the mask)")
    s.add_argument("--detrend", type=DETREND, default=2, metavar="ORDER", help=DETREND_HELP)
    _add_execution(s)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_run)


def _parser_compress(sub) -> None:
    """The ``compress`` command's arguments."""
    s = sub.add_parser("compress", help="compact BTF: truncated PCA of the per-texel ABRDFs")
    s.add_argument("src")
    s.add_argument("dst")
    s.add_argument("--components", type=_number(int, 1, 1 << 16), default=32)
    s.add_argument("--per-view", action="store_true", help="one factorization per view (Sattler et al. 2003)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_compress)


def _parser_calibrate(sub) -> None:
    """The ``calibrate`` command's arguments."""
    s = sub.add_parser("calibrate", help="scale BTF images so the mean follows a measured average BRDF")
    s.add_argument("src")
    s.add_argument("--brdf", required=True, help="curet:N (CUReT sample N's abrdf row) or a table file")
    s.add_argument("dst")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_calibrate)


def _parser_render(sub) -> None:
    """The ``render`` command's arguments."""
    s = sub.add_parser("render", help="render an XML scene (EXR + tone-mapped PNG)")
    s.add_argument("scene")
    s.add_argument("-o", "--out", required=True, help="output .exr")
    s.add_argument("--spp", type=SPP, help="samples per pixel (default: the scene's)")
    s.add_argument("-D", dest="define", action="append", metavar="NAME=VALUE", help="scene parameter ($name)")
    s.add_argument("--variant", help="Mitsuba variant (default: mitsuba_btf's choice)")
    s.add_argument("--denoise", action="store_true",
                   help="denoise the PNG with Intel Open Image Denoise (the EXR stays the raw render)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_render)


def _parser_scene_assets(sub) -> None:
    """The ``scene-assets`` command's arguments."""
    s = sub.add_parser("scene-assets", help="write the meshes, textures and BTFs the shipped scenes read")
    s.add_argument("folder")
    s.add_argument("--btf", action="append", metavar="MATERIAL=PATH", help="use this BTF for a material")
    s.add_argument("--size", type=SIDE, default=64, help="texel size of ground-truth BTFs made here (default 64)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_scene_assets)


def _parser_pack(sub) -> None:
    """The ``pack`` command's arguments."""
    s = sub.add_parser("pack", help="pack a BTF's images into one memory-mapped file (texels.npy) for fast loading")
    s.add_argument("btf", help="BTF folder (every image written)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=_cmd_pack)


def _parser_ubo(sub) -> None:
    """The ``ubo`` command's arguments."""
    s = sub.add_parser("ubo", help="import a Bonn UBO2003/ATRIUM zip (or UBO2014 .btf) into a BTF, or export one")
    s.add_argument("direction", choices=["import", "export"])
    s.add_argument("src", help="import: ZIP or .btf file; export: our BTF folder")
    s.add_argument("dst", help="import: BTF folder to write; export: ZIP to write")
    s.add_argument("--exposure", type=_number(float, 1e-6, 1e6), default=None,
                   help="export: factor on the linear values before 8-bit sRGB encoding (default 1: a pixel is "
                        "our radiance under unit irradiance, rho*cos/pi for a Lambertian plane; readers that "
                        "return pixel/pi, such as pixel^2.2/pi, want pi)")
    s.add_argument("--resume", action="store_true",
                   help="import of a UBO2003/ATRIUM zip: continue an interrupted one")
    s.add_argument("--quiet", action="store_true")
    _add_execution(s)
    s.set_defaults(fn=_cmd_ubo)


#: The subcommands, in ``--help`` order: each adds its parser to the subparsers.
COMMANDS = (
    _parser_info,
    _parser_validate,
    _parser_import,
    _parser_capture,
    _parser_recover,
    _parser_synth_height,
    _parser_synthesize,
    _parser_demo,
    _parser_run,
    _parser_compress,
    _parser_calibrate,
    _parser_render,
    _parser_scene_assets,
    _parser_pack,
    _parser_ubo,
)


def build_parser() -> argparse.ArgumentParser:
    """The command line: one subcommand per :data:`COMMANDS` entry."""
    p = _Parser(prog="mitsuba-btf", description="Synthesize and render Bidirectional Texture Functions.")
    sub = p.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    return p


def _value_flags(parser: argparse.ArgumentParser) -> set:
    """Every option string, over the parser and its subcommands, that takes a value."""
    flags = set()
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                flags |= _value_flags(sub)
        elif a.option_strings and a.nargs != 0:
            flags.update(a.option_strings)
    return flags


def _attach_dash_values(argv: list, value_flags: set) -> list:
    """``--grid -3x8`` as ``--grid=-3x8``: argparse takes a value that starts with a dash and is no
    number for an unknown option, and the project's own check would never name what is wrong."""
    out, i = [], 0
    while i < len(argv):
        t = argv[i]
        if t in value_flags and i + 1 < len(argv) and re.match(r"^-[\d.]", argv[i + 1]):
            out.append(f"{t}={argv[i + 1]}")
            i += 2
            continue
        out.append(t)
        i += 1
    return out


def main(argv=None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(_attach_dash_values(argv, _value_flags(parser)))
    try:
        return int(args.fn(args) or 0)
    except InputError as e:
        where = f"argument {flag(e.param)}: " if e.param and not e.path else ""
        text = e.message(lambda name, value: flag(name) if value is True else f"{flag(name)} {value}",
                         with_where=not where)
        print(f"mitsuba-btf: error: {where}{text}", file=sys.stderr)
        return 2
    except OSError as e:
        # An output (or input) the system refuses: a parent that is a file, no
        # permission, a full disk.  The user's to fix, not a bug: one line.
        where = f"{e.filename}: " if e.filename else ""
        print(f"mitsuba-btf: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mitsuba-btf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
