"""``mitsuba-btf`` command line: thin wrappers over the package's functions.

Bad input prints one line ``mitsuba-btf: error: FILE: problem`` and exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import InputError


def _cmd_info(args) -> int:
    if args.file:
        from .io import btf_info  # available once the BTF file format exists
        print(json.dumps(btf_info(args.file), indent=1))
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
    from .io.samples import load_sample_set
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
        out = import_curet(args.folder, args.out)
    else:
        out = import_light_list(args.folder, args.lights, args.out)
    s = load_sample_set(out)
    print(f"wrote {out / 'samples.json'}: {len(s)} images")
    return 0


def _cmd_capture(args) -> int:
    import numpy as np
    from .io.images import read_image
    from .io.settings import resolve_settings
    from .materials import MATERIALS
    from .render.capture import capture
    if args.material not in MATERIALS:
        raise InputError(None, f"unknown material {args.material!r}; choose one of {', '.join(sorted(MATERIALS))}")
    settings = resolve_settings(args.conditions)
    height = read_image(args.height) if args.height else None
    albedo = read_image(args.albedo) if args.albedo else None
    if albedo is not None and height is None:
        raise InputError(args.albedo, "--albedo needs --height")
    if height is not None and height.ndim == 3:
        height = height[..., 0]
    if height is not None and not np.all(np.isfinite(height)):
        raise InputError(args.height, "height field has NaN or Inf")
    out = capture(args.material, args.out, settings, size=args.size, seed=args.seed,
                  rectified=not args.unrectified, spp=args.spp, height=height, albedo=albedo,
                  preview=args.preview, overwrite=args.force, progress=not args.quiet)
    print(f"wrote {out}: {len(settings)} images" + (f", contact sheet {out / 'contact_sheet.png'}" if args.preview else ""))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mitsuba-btf", description="Synthesize and render Bidirectional Texture Functions.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("info", help="variant, libLLVM and versions (or describe a BTF file)")
    s.add_argument("file", nargs="?", help="a BTF file to describe")
    s.set_defaults(fn=_cmd_info)

    s = sub.add_parser("validate", help="check a sample set folder")
    s.add_argument("folder")
    s.add_argument("--min-images", type=int, default=0, help="fail unless the set has at least this many images")
    s.set_defaults(fn=_cmd_validate)

    s = sub.add_parser("import", help="write samples.json for a CUReT folder or a light-list photo set")
    s.add_argument("layout", choices=["curet", "lights"])
    s.add_argument("folder")
    s.add_argument("--out", help="folder for samples.json (default: the input folder)")
    s.add_argument("--lights", help="light list file (default: lights.txt here or in the parent)")
    s.set_defaults(fn=_cmd_import)

    s = sub.add_parser("capture", help="render a ground-truth sample set of a built-in material")
    s.add_argument("material")
    s.add_argument("out")
    s.add_argument("--conditions", default="curet", help="curet | curet92 | grid:NTxNP | FILE (default curet)")
    s.add_argument("--size", type=int, default=256, help="patch side in pixels (default 256)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--spp", type=int, default=32, help="samples per pixel (default 32)")
    s.add_argument("--unrectified", action="store_true", help="write view-plane (foreshortened) images")
    s.add_argument("--height", help="render this height field (EXR, pixel units) instead of the generator's")
    s.add_argument("--albedo", help="albedo map for --height")
    s.add_argument("--preview", action="store_true", help="also write contact_sheet.png of ~12 settings")
    s.add_argument("--force", action="store_true", help="replace OUT if it exists")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(fn=_cmd_capture)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except InputError as e:
        print(f"mitsuba-btf: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mitsuba-btf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
