"""The strongest non-BTF baseline a Mitsuba user would build: a spatially varying ``principled`` BSDF
fitted to the sample images by Mitsuba's differentiable evaluation.

Model, per texel of the recovered height field's grid: ``bumpmap`` (the
recovered height, as the bump-map baseline uses it) around ``principled``
with a ``base_color`` map (RGB), a ``roughness`` map and one ``specular``
value for the whole material (Mitsuba's ``principled`` takes ``specular`` as
a float only).  ``metallic`` is 0: the materials are dielectrics.

Fit: every sample image is a rectified, linear photograph under a
unit-irradiance directional light, so its pixel at texel ``p`` is
``f(p, view, light) cos θ_light``, which is what ``BSDF.eval`` returns for
the texel's surface interaction.  The fit evaluates the Mitsuba BSDF itself
(AD variant, ``mi.traverse`` parameters) at every texel for a random batch
of samples per step and minimizes the mean squared error in
``log(1 + value / scale)`` (highlights do not swamp the diffuse part), with
Adam.  What it cannot model is what a BTF stores: cast shadows,
masking, parallax and interreflection of the relief.  With ``masks`` (the
default) the recovered relief says, per sample, which point each pixel shows
and whether it is lit (:func:`visibility`): the model is evaluated at that
point and shadowed pixels are left out, so shadows do not darken the fitted
base colour.

Usage (what ``eval_scene.py`` does)::

    maps = fit_principled(samples, height, albedo)      # arrays on the samples' grid
    bsdf = principled_bsdf(maps, height_exr, ...)       # the scene's BSDF dict
"""

from __future__ import annotations

import numpy as np

import mitsuba_btf  # noqa: F401  (selects the variant)
import drjit as dr
import mitsuba as mi

from mitsuba_btf.directions import angles_to_vector


def _bitmap(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, np.float32)
    return {"type": "bitmap", "bitmap": mi.Bitmap(a if a.ndim == 3 else a[..., None]), "raw": True,
            "filter_type": "bilinear", "wrap_mode": "repeat"}


def _model(height_px: np.ndarray, base: np.ndarray, rough: np.ndarray, specular: float) -> dict:
    H, W = height_px.shape
    return {"type": "bumpmap", "scale": 1.0,  # one tile = the patch: heights in patch widths (see scenes.bump_height)
            "arbitrary": _bitmap(height_px / W),
            "bsdf": {"type": "principled", "base_color": _bitmap(base), "roughness": _bitmap(rough),
                     "specular": float(specular), "metallic": 0.0}}


def _interactions(H: int, W: int, view_dirs: np.ndarray, uv: np.ndarray | None = None):
    """Surface interactions for each view (stacked), in the BTF's frame.

    At every texel centre, or at ``uv`` ``(len(view_dirs), 2, H, W)``: the points each pixel shows.
    """
    n = len(view_dirs) * H * W
    if uv is None:
        rr, cc = np.mgrid[0:H, 0:W]
        u = np.tile(((cc + 0.5) / W).ravel(), len(view_dirs))
        v = np.tile(((rr + 0.5) / H).ravel(), len(view_dirs))
    else:
        u, v = np.mod(uv[:, 0], 1.0).ravel(), np.mod(uv[:, 1], 1.0).ravel()
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(u.astype(np.float32), v.astype(np.float32))
    si.p = mi.Point3f(u.astype(np.float32), -v.astype(np.float32), 0.0)
    si.n = mi.Normal3f(0, 0, 1)
    # BTF frame: x along +u (columns), y toward -v (rows run down the image); one patch = 1 world unit.
    si.sh_frame = mi.Frame3f(mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1))
    si.dp_du = mi.Vector3f(1, 0, 0)
    si.dp_dv = mi.Vector3f(0, -1, 0)
    wi = np.repeat(view_dirs, H * W, axis=0).astype(np.float32)
    si.wi = mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2])
    return si


def visibility(height_px: np.ndarray, settings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: the uv each pixel shows ``(N, 2, H, W)`` and whether it is lit ``(N, H, W)``.

    From the relief (:func:`mitsuba_btf.render.independent.seen_points`): the fit then
    evaluates the model at the point a pixel shows, and only where that point is lit.
    """
    from mitsuba_btf.render.independent import seen_points
    uv, lit = [], []
    for st in np.asarray(settings, np.float64):
        u, v, k = seen_points(height_px, st)
        uv.append(np.stack([u, v]))
        lit.append(k)
    return np.stack(uv).astype(np.float32), np.stack(lit)


def fit_principled(samples, height_px: np.ndarray, albedo: np.ndarray, steps: int = 240, batch: int = 12,
                   lr: float = 0.03, seed: int = 0, progress: bool = False, masks: bool = True,
                   holdout: int = 8) -> dict:
    """Fit base colour, roughness and specular of ``bumpmap(principled)`` to a sample set.

    Parameters
    ----------
    samples : mitsuba_btf.io.samples.SampleSet
        Rectified images, linear (resampled onto the height field's grid ``(H, W)`` if they differ).
    height_px : ndarray ``(H, W)``
        Recovered height, pixel units.
    albedo : ndarray ``(H, W, 3)``
        Recovered albedo: the base colour's starting point.
    masks : bool
        Fit each pixel at the point it shows, and only where that point is lit, by the
        relief ``height_px`` (:func:`visibility`): what the model cannot describe (cast
        shadows, occlusion, parallax) is left out of the fit rather than averaged into it.
    holdout : int
        Every ``holdout``-th sample is left out of the fit and predicted after it (0: none).

    Returns
    -------
    dict
        ``base_color`` ``(H, W, 3)``, ``roughness`` ``(H, W)``, ``specular`` (float), ``loss`` (last),
        ``heldout_rel_rmse``: on the left-out samples' lit pixels, the RMS error of the model's
        prediction over the RMS of the images (linear), and ``heldout`` (their indices).
    """
    if not mi.variant().endswith(("ad_rgb",)) or mi.variant().startswith("scalar"):
        raise RuntimeError(f"fitting needs a vectorized AD RGB variant, not {mi.variant()}")
    H, W = height_px.shape
    imgs = np.stack([np.asarray(samples.image(i), np.float32)[..., :3] for i in range(len(samples))])
    if imgs.shape[1:3] != (H, W):
        # Recovery works on the crop resized to its working size: bring the samples onto that grid.
        from skimage.transform import resize
        imgs = np.stack([resize(im, (H, W, 3), order=1, anti_aliasing=True) for im in imgs]).astype(np.float32)
    st = np.asarray(samples.settings, np.float64)
    seen, lit = visibility(height_px, st) if masks else (None, np.ones((len(st), H, W), bool))
    scale = float(np.percentile(imgs, 50)) + 1e-4
    bsdf = mi.load_dict(_model(height_px, np.clip(albedo, 0.02, 0.98), np.full((H, W), 0.5), 0.5))
    params = mi.traverse(bsdf)
    keys = {"base": "nested_bsdf.base_color.data", "rough": "nested_bsdf.roughness.data",
            "spec": "nested_bsdf.specular"}
    opt = mi.ad.Adam(lr=lr)
    # Unconstrained variables: logit of base colour and roughness, log of specular.
    logit = lambda x: np.log(x / (1 - x))  # noqa: E731
    opt["base"] = mi.TensorXf(logit(np.clip(albedo, 0.02, 0.98)).astype(np.float32))
    opt["rough"] = mi.TensorXf(np.zeros((H, W, 1), np.float32))
    opt["spec"] = mi.Float(0.0)
    rng = np.random.default_rng(seed)
    held = np.arange(len(st))[::holdout] if holdout and len(st) > 2 * holdout else np.array([], int)
    train = np.setdiff1d(np.arange(len(st)), held)
    ctx = mi.BSDFContext()

    def predict(pick):
        si = _interactions(H, W, angles_to_vector(st[pick, 0], st[pick, 1]), None if seen is None else seen[pick])
        wo = np.repeat(angles_to_vector(st[pick, 2], st[pick, 3]), H * W, axis=0).astype(np.float32)
        return bsdf.eval(ctx, si, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]))
    loss_v = float("nan")
    it = range(steps)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="fit principled", unit="step")
    for _ in it:
        pick = rng.choice(train, min(batch, len(train)), replace=False)
        sig = lambda t: 1 / (1 + dr.exp(-t))  # noqa: E731
        params[keys["base"]] = sig(opt["base"])
        params[keys["rough"]] = 0.02 + 0.98 * sig(opt["rough"])
        params[keys["spec"]] = dr.exp(opt["spec"]) * 0.5
        params.update()
        val = predict(pick)
        ref = imgs[pick].reshape(-1, 3)
        d = [dr.log(1 + dr.maximum(getattr(val, c), 0) / scale) - mi.Float(np.log1p(ref[:, k] / scale).astype(np.float32))
             for k, c in enumerate("xyz")]
        # The weights are normalized as data, not divided by a Python float: a literal that changes
        # every step would compile a new kernel every step.
        w = lit[pick].ravel().astype(np.float32)
        w /= max(float(w.sum()), 1.0)
        loss = dr.sum((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) * mi.Float(w))
        dr.backward(loss)
        opt.step()
        loss_v = float(np.asarray(loss).ravel()[0])
        if progress:
            it.set_postfix(loss=f"{loss_v:.4f}")
    err = num = 0.0
    for k in range(0, len(held), batch):
        pick = held[k:k + batch]
        with dr.suspend_grad():
            val = np.stack([np.array(getattr(predict(pick), c)) for c in "xyz"], -1)
        w = lit[pick].reshape(-1, 1)
        err += float(np.sum(w * (val - imgs[pick].reshape(-1, 3)) ** 2))
        num += float(np.sum(w * imgs[pick].reshape(-1, 3) ** 2))
    base = 1 / (1 + np.exp(-np.array(opt["base"])))
    rough = 0.02 + 0.98 / (1 + np.exp(-np.array(opt["rough"])))
    spec = float(np.exp(np.array(opt["spec"]).ravel()[0]) * 0.5)
    return {"base_color": base.astype(np.float32), "roughness": rough[..., 0].astype(np.float32),
            "specular": spec, "loss": loss_v, "heldout": held.tolist(),
            "heldout_rel_rmse": float(np.sqrt(err / num)) if num > 0 else None}


def principled_bsdf(base_color_exr, roughness_exr, specular: float, height_exr, tiles_u: float, tiles_v: float,
                    tile_world: float) -> dict:
    """The fitted model as a scene BSDF: maps (EXR files on the scene's texture layout) tiled like the BTF."""
    uv = mi.ScalarTransform4f().scale([tiles_u, tiles_v, 1])
    tex = lambda f: {"type": "bitmap", "filename": str(f), "raw": True, "to_uv": uv}  # noqa: E731
    return {"type": "bumpmap", "scale": float(tile_world), "arbitrary": tex(height_exr),
            "bsdf": {"type": "principled", "base_color": tex(base_color_exr), "roughness": tex(roughness_exr),
                     "specular": float(specular), "metallic": 0.0}}
