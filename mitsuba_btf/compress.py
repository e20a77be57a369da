"""Compact BTFs (paper Sec. 6.4) and global BRDF enforcement (paper Sec. 8).

- :func:`compress_btf`: the truncated principal-component factorization of
  the per-texel ABRDFs (:mod:`mitsuba_btf.io.btf_pca`), rendered directly by
  the ``btf`` plugin.
- :func:`calibrate_btf`: scale each image so that the material's mean
  reflectance per setting follows a measured average BRDF (e.g. a CUReT row
  of ``abrdf.dat``, shipped in the package), interpolated to the BTF's
  settings with the Eq. 8 weights.  A stored value is radiance per unit
  irradiance, so the target mean of image i is ``abrdf(C_i) * cos θ_light,i``.
  Pure scaling leaves the relative contrast (std / mean) of every image as it was.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

import numpy as np

from .directions import EQ8_GAMMA, EQ8_M, curet_conditions, eq8_weights
from .errors import InputError
from .io.atomic import atomic_folder, check_output
from .io.btf import BTF
from .io.btf_pca import factorize_groups, view_groups, write_pca_btf
from .io.images import to_gray


def compress_btf(src: BTF, out, components: int = 32, progress: bool = False, half_basis: bool = True,
                 per_view: bool = False) -> BTF:
    """Write ``out`` as the ``components``-term factorization of ``src``; returns it opened.

    ``components`` is clipped to the rank bound ``min(H·W, N·C)``, where the
    factorization is exact.  ``half_basis=False`` stores the per-texel
    coefficients as float32 (then a full-rank factorization reproduces the
    images to float precision).  ``per_view`` factorizes the settings of
    each view on their own (Sattler et al. 2003): more storage (one set of
    per-texel coefficients per view), a better fit for the same K.
    """
    if components < 1:
        raise InputError(None, f"must be >= 1, got {components}", param="components")
    check_output(out, overwrite=False, folder=True, inputs=(src.path,))
    if src.layout != "images":
        raise InputError(src.path, "already compressed")
    _require_complete(src)
    groups = view_groups(src.settings) if per_view else None
    coef, basis, mean, group, kept = factorize_groups(src.load_all(np.float16), groups, components, progress=progress)
    header = dict(src.header)
    method = "PCA of the per-texel ABRDFs (randomized SVD)" + (", per view" if per_view else "")
    header["meta"] = dict(src.meta, compression={"method": method, "components": int(coef.shape[2]),
                                                 "groups": int(coef.shape[0]),
                                                 "variance_kept": kept, "source": str(src.path)})
    write_pca_btf(out, header, coef, basis, mean, group, half=half_basis)
    return BTF.open(out)


def curet_abrdf(sample: int) -> np.ndarray:
    """CUReT's measured average BRDF of material sample ``sample`` (1–61) at its 205 conditions.

    Source: the CUReT database (Dana et al., ACM TOG 1999), ``abrdf.dat``,
    shipped as ``mitsuba_btf/data/curet_abrdf.dat``.
    """
    ref = importlib.resources.files("mitsuba_btf") / "data" / "curet_abrdf.dat"
    rows = np.loadtxt(str(ref))
    hit = rows[rows[:, 0] == sample]
    if len(hit) != 1:
        raise InputError(None, f"CUReT sample {sample} not in abrdf.dat (1-61)")
    return hit[0, 1:206]


def read_brdf_table(spec: str) -> tuple[np.ndarray, np.ndarray]:
    """``curet:N`` or a text file of ``view θ, view φ, light θ, light φ, value`` lines → (settings, values)."""
    if spec.lower().startswith("curet:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError:
            raise InputError(None, f"{spec!r}: expected curet:N with N in 1-61", param="brdf") from None
        return curet_conditions(), curet_abrdf(n)
    path = Path(spec)
    if not path.is_file():
        raise InputError(path, "BRDF table not found")
    rows = []
    for ln, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#")[0].strip()
        if not line:
            continue
        try:
            vals = [float(x) for x in line.replace(",", " ").split()]
        except ValueError:
            if not rows:
                continue  # header
            raise InputError(path, f"line {ln}: not numbers") from None
        if len(vals) != 5:
            raise InputError(path, f"line {ln}: expected 5 numbers (view θ, φ, light θ, φ, value)")
        rows.append(vals)
    a = np.asarray(rows)
    if len(a) == 0 or not np.all(np.isfinite(a)):
        raise InputError(path, "no finite rows")
    return a[:, :4], a[:, 4]


def _require_complete(src: BTF) -> None:
    c = src.check()
    if c["damaged"]:
        i, why = next(iter(c["damaged"].items()))
        raise InputError(src.image_path(i), f"damaged image of setting {i} ({why}); "
                                            f"{len(c['damaged'])} damaged in all (`mitsuba-btf info` lists them)")
    if c["missing"]:
        raise InputError(src.path, f"{len(c['missing'])} images not written yet")


def calibrate_btf(src: BTF, table_settings, table_values, out, m: int = EQ8_M, gamma: float = EQ8_GAMMA,
                  isotropic: bool = True, progress: bool = False) -> BTF:
    """Scale every image so its mean follows the table (see the module doc); returns the new BTF."""
    s = src.settings
    idx, w, _ = eq8_weights(s, table_settings, m, gamma=gamma, isotropic=isotropic)
    brdf = (w * np.clip(np.asarray(table_values, dtype=np.float64), 0, None)[idx]).sum(1)
    target = brdf * np.cos(np.radians(s[:, 2]))
    out = check_output(out, overwrite=False, folder=True, inputs=(src.path,))
    if src.layout != "images":
        raise InputError(src.path, "calibrate needs an uncompressed BTF (layout 'images')")
    _require_complete(src)
    # Built in atomic_folder's hidden sibling: a bad source image or a kill
    # leaves no half-calibrated BTF under ``out``.
    with atomic_folder(out) as tmp:
        tmp.rmdir()  # BTF.create makes the folder itself
        out_btf = BTF.create(tmp, s, src.shape, dict(src.meta, calibrated={"m": m, "gamma": gamma,
                                                                         "isotropic": isotropic}),
                             pixel_type=src.pixel_type)
        it = range(len(src))
        if progress:
            from tqdm import tqdm
            it = tqdm(it, desc="calibrate", unit="img")
        scales = np.empty(len(src))
        for i in it:
            img = src.image_at(i)
            mean = float(to_gray(img if img.shape[2] == 3 else img[..., 0]).mean())
            scales[i] = target[i] / mean if mean > 0 else 0.0
            out_btf.write(i, img * scales[i])
        out_btf.update_meta(calibration_scales=scales.round(6).tolist())
    return BTF.open(out)
