"""The ``btf`` BSDF plugin (:class:`BTFBSDF`): render a stored BTF, blending stored images with Eq. 8 weights.

Mitsuba plugin classes derive from the active variant's ``mi.BSDF``, so this
module is imported once per variant (:func:`mitsuba_btf.plugin.btf_class`
reloads it when the variant changes); its parameters are documented on the
class.  The class wires three parts: a lookup (which stored settings, with
which weights: :mod:`mitsuba_btf.plugin.interpolation`), the texel store
(:mod:`mitsuba_btf.plugin.texels`) and the BSDF interface (radiometry,
sampling), which is here.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..directions import EQ8_GAMMA, covers_azimuths, resolve_interpolation
from ..io.btf import BTF
from .backend import Backend
from .interpolation import LOOKUPS
from .texels import load_texels

#: The variant this module was imported for; :func:`mitsuba_btf.plugin.btf_class` reloads it for another.
VARIANT = mi.variant()
_B = Backend(VARIANT)


class BTFBSDF(mi.BSDF):
    """The ``btf`` BSDF: render a stored BTF, blending stored images with Eq. 8 weights.

    .. list-table::
       :header-rows: 1

       * - Parameter
         - Type
         - Description
         - Default
       * - ``filename``
         - string
         - The BTF folder (:mod:`mitsuba_btf.io.btf`; plain or compressed layout).
         - (required)
       * - ``to_uv``
         - transform
         - Affine transform of the surface's uv before lookup (tiling/scale); only
           its 2-D part is used.  Lookups wrap around, so ``scale`` tiles the BTF.
         - identity
       * - ``interpolation``
         - string
         - ``eq8`` (the M nearest stored settings, Eq. 8 weights), ``nearest``
           (one image), ``quadrilinear`` (regular ``grid`` BTFs only), or ``auto``:
           ``quadrilinear`` on a full regular grid, else ``eq8``
           (:func:`mitsuba_btf.directions.resolve_interpolation`).
         - ``auto``
       * - ``m``, ``beta``, ``gamma``
         - int, float, float
         - Eq. 8 neighbour count (``nearest`` accepts and ignores it), Eq. 6 light
           weight, Eq. 8 falloff (per radian).
         - 4, 1.0, 8.0
       * - ``isotropic``
         - bool
         - Eq. 7 lookup: neighbours by Eq. 7 (the view azimuth relative to the
           light's), for reduced BTFs that store few light azimuths.  A BTF that
           samples all view and light azimuths
           (:func:`mitsuba_btf.directions.covers_azimuths`) needs no symmetry:
           its images already hold every azimuth.
         - true only for a BTF marked ``isotropic`` that does not cover the azimuths
       * - ``rotate_texels``
         - bool
         - With ``isotropic``: also rotate (and reflect) each image's texel lookup
           about the normal so its light azimuth matches the query's (Eq. 7
           applied to the texture).  On a curved surface the query's local light
           azimuth changes from point to point, so the texture swirls; without
           it the texture stays in place and only the shading follows Eq. 7.
         - false
       * - ``filter``
         - string
         - Texel filter, ``bilinear`` or ``nearest``.
         - ``bilinear``
       * - ``stochastic``
         - bool
         - Stochastic filtering: each call returns one image's texel, picked with
           the Eq. 8 and bilinear weights, so renders converge to the same image
           at one texel gather per call (vectorized variants).
         - false
       * - ``table_theta``, ``table_phi``
         - int
         - Cells per hemisphere (polar, azimuth) of the precomputed candidate tables
           (:mod:`mitsuba_btf.plugin.candidates`): each cell holds every stored setting
           that can be among the M nearest of a query inside it, and ``eval`` picks
           the query's own M nearest among them.  A BTF holding every view with
           every light (a product set: UBO's, the project's grids) uses two 2-D
           tables at four times this resolution.
         - 12, 24
       * - ``exact``
         - bool
         - Other BTFs (CUReT-like sets, ``isotropic``): true builds the exact
           4-D or 3-D table whatever it costs; false keeps the M settings nearest
           each cell's centre (fewer gathers, but a query near a cell's border
           may get another set than its own).  Product sets are always exact.
         - exact where it builds within about a second, with at most 160
           candidates per cell

    Radiometry: a stored BTF value is the outgoing radiance under a unit
    irradiance directional light (it contains cos θ_light, see
    :mod:`mitsuba_btf.render`), so in radiance transport ``eval`` returns the
    blended value directly (Mitsuba's ``eval`` includes the cosine of ``wo``).
    Before blending, each image is divided by the cosine of its own light and
    the blend multiplied by the query's: an exact BTF of a Lambertian plane is
    reproduced at every light angle, and values vanish at the horizon.  In
    importance transport (light tracing) the roles of ``wi``/``wo`` swap and the
    value is converted with the cosines accordingly.  The BSDF is one-sided like
    Mitsuba's ``diffuse``: zero when ``wi`` or ``wo`` is below the surface
    (wrap it in ``twosided`` for two-sided use).  ``sample`` draws ``wo`` from the
    cosine-weighted hemisphere; ``pdf`` and ``eval_pdf`` agree with it.

    Compressed BTFs (``layout: "pca"``, :mod:`mitsuba_btf.io.btf_pca`) are
    rendered from their factors: the Eq. 8 weights are applied to the M
    settings' rows of the small per-setting table first, then one texel's K
    coefficients (one contiguous row) are read and dotted with the blend — the
    images are never decompressed in memory (:mod:`mitsuba_btf.plugin.texels`).

    The interpolation modes are the classes of
    :data:`mitsuba_btf.plugin.interpolation.LOOKUPS`; texel access (images,
    PCA factors, filters) is :mod:`mitsuba_btf.plugin.texels`.

    XML::

        <bsdf type="btf">
            <string name="filename" value="pebbles.btf"/>
            <transform name="to_uv"><scale x="4" y="4"/></transform>
        </bsdf>

    Python::

        import mitsuba_btf
        bsdf = mi.load_dict({"type": "btf", "filename": "pebbles.btf", "interpolation": "eq8"})

    Kernels are written once with drjit and run in scalar, llvm and cuda
    variants, rgb and mono.  The plugin never changes drjit's process-wide flags.
    """

    def __init__(self, props):
        super().__init__(props)
        if "filename" not in props:
            raise ValueError("btf: the 'filename' parameter is required")
        # Relative paths resolve like Mitsuba's own plugins: against the scene file's folder.
        self.filename = str(mi.file_resolver().resolve(str(props["filename"])))
        self.btf = BTF.open(self.filename)
        mode = props.get("interpolation", "auto")
        try:
            self.interpolation = resolve_interpolation(mode, self.btf.settings)
        except ValueError as e:
            raise ValueError(f"btf: {e}") from None
        # Eq. 7 at render time only where the BTF lacks azimuths (class doc, ``isotropic``).
        reduced = bool(self.btf.meta.get("isotropic", False)) and not covers_azimuths(self.btf.settings)
        # Every property is read, even where a mode ignores it (``nearest`` and ``m``), so that a
        # scene can switch the interpolation alone without Mitsuba refusing an unreferenced one.
        options = {"m": int(props.get("m", 4)), "beta": float(props.get("beta", 1.0)),
                   "gamma": float(props.get("gamma", EQ8_GAMMA)), "isotropic": bool(props.get("isotropic", reduced)),
                   "rotate_texels": bool(props.get("rotate_texels", False)),
                   "table_theta": int(props.get("table_theta", 12)), "table_phi": int(props.get("table_phi", 24)),
                   "exact": None if props.get("exact", None) is None else bool(props.get("exact"))}
        # Stochastic filtering needs integer hashing of the query: vectorized variants only.
        self.stochastic = bool(props.get("stochastic", False)) and not _B.scalar
        to_uv = props.get("to_uv", mi.ScalarTransform4f())
        M = np.array(to_uv.matrix, dtype=np.float64).reshape(4, 4)
        self.uv_matrix = [float(M[0, 0]), float(M[0, 1]), float(M[0, 3]), float(M[1, 0]), float(M[1, 1]), float(M[1, 3])]
        self.tex = load_texels(self.btf, props.get("filter", "bilinear"), _B)
        self.lookup = LOOKUPS[self.interpolation](self.btf.settings, options, _B)
        self.inv_cos = _B.array(1.0 / np.cos(np.radians(self.btf.settings[:, 2])))
        reflection_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide | mi.BSDFFlags.SpatiallyVarying
        self.m_components = [reflection_flags]
        self.m_flags = reflection_flags

    # -- sizes (benchmarks) -------------------------------------------------
    @property
    def N(self) -> int:
        return self.tex.N

    @property
    def Ht(self) -> int:
        return self.tex.H

    @property
    def Wt(self) -> int:
        return self.tex.W

    @property
    def C(self) -> int:
        return self.tex.C

    @property
    def texel_bytes(self) -> int:
        """Bytes of the loaded texels (or factors)."""
        return self.tex.nbytes

    def table_bytes(self) -> int:
        """Bytes of lookup structures besides the texels."""
        return self.lookup.nbytes()

    # -- a query -------------------------------------------------------------
    @staticmethod
    def _angles(w):
        theta = dr.acos(dr.clip(w.z, -1.0, 1.0))
        phi = dr.atan2(w.y, w.x)
        return theta, phi

    def _neighbours(self, wv, wl, active):
        return self.lookup.neighbours(*self._angles(wv), *self._angles(wl), active)

    def _uv(self, si):
        m = self.uv_matrix
        u = m[0] * si.uv.x + m[1] * si.uv.y + m[2]
        v = m[3] * si.uv.x + m[4] * si.uv.y + m[5]
        return u, v

    def _lookup(self, si, wv, wl, active=True):
        u, v = self._uv(si)
        # BTF frame: x along +u (columns), y toward -v (image rows run down).  Mitsuba's
        # shading frame has t = n x s, which points along +dp/dv on some meshes: mirror y there.
        flip = dr.dot(si.sh_frame.t, si.dp_dv) > 0
        wv = mi.Vector3f(wv.x, dr.select(flip, -wv.y, wv.y), wv.z)
        wl = mi.Vector3f(wl.x, dr.select(flip, -wl.y, wl.y), wl.z)
        if self.stochastic:
            return self._lookup_stochastic(u, v, wv, wl, active)
        tex = self.tex
        nodes = self._neighbours(wv, wl, active)
        if _B.scalar and tex.blends_in_numpy and all(xf is None for _, _, xf in nodes):
            weighted = [(j, w * _B.gather(self.inv_cos, j)) for j, w, _ in nodes]
            return self._colour(tex.fetch_blend(weighted, tex.taps(u, v)), dr.maximum(wl.z, 0.0))
        acc = [0.0] * tex.C
        shared = None
        blended = []
        for j, w, xf in nodes:
            # Each image divided by its own light cosine (class doc).
            w = w * _B.gather(self.inv_cos, j)
            if xf is None and tex.shared_blend:
                blended.append((j, w))
                continue
            if xf is None:
                shared = shared or tex.taps(u, v)
                taps = shared
            else:
                taps = tex.taps(*self._transform_uv(u, v, *xf))
            vals = tex.fetch(j, taps)
            for c in range(tex.C):
                acc[c] = acc[c] + w * vals[c]
        if blended:
            vals = tex.reconstruct(tex.blend(blended), tex.taps(u, v))
            acc = [a + b for a, b in zip(acc, vals)]
        return self._colour(acc, dr.maximum(wl.z, 0.0))

    def _colour(self, acc, scale):
        if _B.mono:
            val = acc[0] if self.C == 1 else 0.212671 * acc[0] + 0.715160 * acc[1] + 0.072169 * acc[2]
            return mi.Color1f(val * scale)
        if self.C == 1:
            return mi.Color3f(acc[0] * scale)
        return mi.Color3f(acc[0] * scale, acc[1] * scale, acc[2] * scale)

    def _lookup_stochastic(self, u, v, wv, wl, active=True):
        """Stochastic filtering: one image picked with probability w_i, one texel with the
        bilinear weights.  Its expectation is the Eq. 8 blend of bilinear lookups, so a
        Monte Carlo render converges to the deterministic one, at one gather per call
        (Pharr et al., "Filtering After Shading With Stochastic Texture Filtering", 2024).
        The random numbers hash the query, so a call is deterministic."""
        bits = [dr.reinterpret_array(mi.UInt32, x) for x in (u, v, wv.x, wv.y, wl.x, wl.y)]
        h0, h1 = mi.sample_tea_32(bits[0] ^ (bits[2] * 0x9E3779B9), bits[1] ^ (bits[4] * 0x85EBCA6B), 4)
        h2, h3 = mi.sample_tea_32(h0 ^ bits[3], h1 ^ bits[5], 4)
        to_unit = lambda h: mi.Float(h >> 8) * (1.0 / 16777216.0)  # noqa: E731
        xi, xu, xv = to_unit(h2), to_unit(h3), to_unit(h0 ^ h3)
        picked = None
        acc_w = 0.0
        for k, (j, w, xf) in enumerate(self._neighbours(wv, wl, active)):
            hit = (xi >= acc_w) if k else True
            acc_w = acc_w + w
            if picked is None:
                picked = [j, xf]
            else:
                picked[0] = dr.select(hit, j, picked[0])
                if xf is not None:
                    picked[1] = tuple(dr.select(hit, a, b) for a, b in zip(xf, picked[1]))
        j, xf = picked
        if xf is not None:
            u, v = self._transform_uv(u, v, *xf)
        vals = self.tex.fetch(j, self.tex.stochastic_tap(u, v, xu, xv))
        return self._colour(vals, _B.gather(self.inv_cos, j) * dr.maximum(wl.z, 0.0))

    def _transform_uv(self, u, v, rot_q, mir_q, rot_i, mir_i):
        # Texel space about the image centre, x right / y up, square texels.
        x = (u - 0.5) * self.Wt
        y = (0.5 - v) * self.Ht
        c, s = dr.cos(rot_q), dr.sin(rot_q)
        x, y = c * x - s * y, s * x + c * y
        y = dr.select(mir_q > 0.5, -y, y)
        y = dr.select(mir_i > 0.5, -y, y)
        c, s = dr.cos(rot_i), dr.sin(rot_i)
        x, y = c * x - s * y, s * x + c * y
        return x / self.Wt + 0.5, 0.5 - y / self.Ht

    # -- BSDF interface ---------------------------------------------------
    def _roles(self, ctx, si, wo):
        # Radiance transport: si.wi looks toward the camera, wo toward the light.
        if ctx.mode == mi.TransportMode.Importance:
            return wo, si.wi
        return si.wi, wo

    def eval(self, ctx, si, wo, active=True):
        wv, wl = self._roles(ctx, si, wo)
        ok = active & (si.wi.z > 0) & (wo.z > 0)
        val = self._lookup(si, wv, wl, ok)  # the lookup skips its search on lanes not kept
        if ctx.mode == mi.TransportMode.Importance:
            # Adjoint: f(wo→view, wi→light) cos(wo); the stored value carries cos(light)=cos(wi).
            val = val * (wo.z / dr.maximum(si.wi.z, 1e-4))
        return dr.select(ok, val, 0.0)

    def pdf(self, ctx, si, wo, active=True):
        ok = active & (si.wi.z > 0) & (wo.z > 0)
        return dr.select(ok, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def sample(self, ctx, si, sample1, sample2, active=True):
        wo = mi.warp.square_to_cosine_hemisphere(sample2)
        bs = mi.BSDFSample3f()
        bs.wo = wo
        bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
        bs.eta = 1.0
        bs.sampled_type = _B.index(+mi.BSDFFlags.DiffuseReflection)
        bs.sampled_component = _B.index(0)
        ok = active & (si.wi.z > 0) & (bs.pdf > 0)
        value = self.eval(ctx, si, wo, ok)
        weight = dr.select(ok & (bs.pdf > 0), value / dr.maximum(bs.pdf, 1e-12), 0.0)
        bs.pdf = dr.select(ok, bs.pdf, 0.0)
        return bs, weight

    def traverse(self, callback):
        for name, attr in self.lookup.traversed.items():
            callback.put(name, getattr(self.lookup, attr), mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return (f"BTFBSDF[filename={self.filename!r}, settings={self.N}, texels={self.Wt}x{self.Ht}x{self.C}, "
                f"interpolation={self.lookup.describe()}, filter={self.tex.filter}, stochastic={self.stochastic}]")
