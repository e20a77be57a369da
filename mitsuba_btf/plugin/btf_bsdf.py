"""The ``btf`` BSDF plugin (:class:`BTFBSDF`): render a stored BTF, blending stored images with Eq. 8 weights.

Mitsuba plugin classes derive from the active variant's ``mi.BSDF``, so this
module is imported once per variant (:func:`mitsuba_btf.plugin.btf_class`
reloads it when the variant changes); its parameters are documented on the
class.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..directions import covers_azimuths, regular_grid_order
from ..io.btf import BTF
from .lookup import build_neighbour_table, canonicalize

_DEG = 180.0 / math.pi

#: The variant this module was imported for; :func:`mitsuba_btf.plugin.btf_class` reloads it for another.
VARIANT = mi.variant()
_SCALAR = VARIANT.startswith("scalar")
_MONO = "mono" in VARIANT


def _gather(arr, idx):
    # Scalar variants have no dynamic-array gather: index the numpy copy.
    if _SCALAR:
        return float(arr[int(idx)])
    return mi.Float(dr.gather(type(arr), arr, idx))


def _as_array(a, dtype=np.float32):
    a = np.ascontiguousarray(a)
    if _SCALAR:
        return a
    if dtype == np.int32 or dtype == np.uint32:
        return mi.UInt32(a.astype(np.uint32))
    if dtype == np.float16:
        return dr.cuda.ad.Float16(a) if mi.variant().startswith("cuda") else dr.llvm.ad.Float16(a)
    return mi.Float(a.astype(np.float32))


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
           (one image), or ``quadrilinear`` (regular ``grid`` BTFs only).
         - ``eq8``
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
         - Cells per hemisphere (polar, azimuth) of the precomputed neighbour table
           (:mod:`mitsuba_btf.plugin.lookup`): each cell holds the M settings nearest
           its centre; the weights use the query's true distances to them.
         - 12, 24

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
    images are never decompressed in memory.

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
        self.interpolation = props.get("interpolation", "eq8")
        if self.interpolation not in ("eq8", "nearest", "quadrilinear"):
            raise ValueError(f"btf: interpolation must be eq8, nearest or quadrilinear, got {self.interpolation!r}")
        # ``m`` is read even where ``nearest`` ignores it, so a scene can switch the
        # interpolation alone without Mitsuba refusing an unreferenced property.
        m = int(props.get("m", 4))
        self.m = 1 if self.interpolation == "nearest" else m
        self.beta = float(props.get("beta", 1.0))
        self.gamma = dr.opaque(mi.Float, float(props.get("gamma", 8.0))) if not _SCALAR else float(props.get("gamma", 8.0))
        # Eq. 7 at render time only where the BTF lacks azimuths (module doc, ``isotropic``).
        reduced = bool(self.btf.meta.get("isotropic", False)) and not covers_azimuths(self.btf.settings)
        self.isotropic = bool(props.get("isotropic", reduced))
        self.rotate_texels = bool(props.get("rotate_texels", False)) and self.isotropic
        # Stochastic filtering needs integer hashing of the query: vectorized variants only.
        self.stochastic = bool(props.get("stochastic", False)) and not _SCALAR
        self.filter = props.get("filter", "bilinear")
        if self.filter not in ("bilinear", "nearest"):
            raise ValueError(f"btf: filter must be bilinear or nearest, got {self.filter!r}")
        to_uv = props.get("to_uv", mi.ScalarTransform4f())
        M = np.array(to_uv.matrix, dtype=np.float64).reshape(4, 4)
        self.uv_matrix = [float(M[0, 0]), float(M[0, 1]), float(M[0, 3]), float(M[1, 0]), float(M[1, 1]), float(M[1, 3])]
        self._load_texels()
        self._build_lookup(int(props.get("table_theta", 12)), int(props.get("table_phi", 24)))
        reflection_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide | mi.BSDFFlags.SpatiallyVarying
        self.m_components = [reflection_flags]
        self.m_flags = reflection_flags

    # -- loading ---------------------------------------------------------
    def _load_texels(self):
        btf = self.btf
        self.N = len(btf)
        self.Ht, self.Wt, self.C = btf.shape
        self.compressed = btf.layout == "pca"
        if self.compressed:
            self._load_compressed()
            return
        data = btf.load_all(np.float16)
        self.texels = _as_array(data.reshape(-1), np.float16 if not _SCALAR else np.float32)
        if not _SCALAR:
            self.texel3_type = dr.cuda.ad.Array3f16 if mi.variant().startswith("cuda") else dr.llvm.ad.Array3f16
        self.texel_bytes = int(data.nbytes)
        del data

    def _load_compressed(self):
        # Per texel its K coefficients padded to whole 4-packets (K4 = 4·ceil(K/4)); per
        # setting and channel the K basis values, same padding, and the mean.  One texel's
        # channel is K4/4 dot products: one packet gather from the (large) texel table and
        # one from the (small, cached) setting table each.
        model = self.btf.model()
        K = model.k
        P, C = self.Ht * self.Wt, self.C
        G = model.groups
        self.pca_groups = G
        self.pca_q = -(-K // 4)
        K4 = 4 * self.pca_q
        half = model.coef.dtype == np.float16 and not _SCALAR
        U = np.zeros((G * P, K4), np.float16 if half else np.float32)
        U[:, :K] = np.asarray(model.coef).reshape(G * P, K)
        V = np.zeros((self.N, C, K4), np.float32)
        V[..., :K] = model.basis
        self.pca_group = _as_array(model.group.astype(np.int32), np.int32)
        if _SCALAR:
            self.pca_U, self.pca_V, self.pca_mean = U.astype(np.float32), V, model.mean.astype(np.float32)
        else:
            self.pca_U = _as_array(U.reshape(-1), np.float16 if half else np.float32)
            self.pca_V = _as_array(V.reshape(-1))
            self.pca_mean = _as_array(model.mean.reshape(-1))
            mod = getattr(dr, "cuda" if mi.variant().startswith("cuda") else "llvm").ad
            self.pca_utype = mod.Array4f16 if half else mod.Array4f
        self.texel_bytes = int(U.nbytes + V.nbytes + model.mean.nbytes)

    def _pca_setting(self, weighted):
        """Σ w_i · (basis, mean) of the settings ``weighted`` = [(j, w), ...]: Eq. 8
        applied before reconstruction, so all images share one reconstruction."""
        C, Q = self.C, self.pca_q
        basis, mean = None, None
        for j, w in weighted:
            if _SCALAR:
                b, m = self.pca_V[int(j)] * w, self.pca_mean[int(j)] * w
                basis, mean = (b, m) if basis is None else (basis + b, mean + m)
                continue
            b = [[dr.gather(mi.Vector4f, self.pca_V, (j * C + c) * Q + q) * w for q in range(Q)]
                 for c in range(C)]
            m = [_gather(self.pca_mean, j * C + c) * w for c in range(C)]
            if basis is None:
                basis, mean = b, m
            else:
                basis = [[x + y for x, y in zip(bc, ac)] for bc, ac in zip(b, basis)]
                mean = [x + y for x, y in zip(m, mean)]
        return basis, mean

    def _pca_reconstruct(self, setting, taps, j=None):
        """Colour (list of C values) of the filtered texels ``taps`` for a blended setting;
        ``j``: a setting of the blend's group (per-view factors), None for global ones."""
        basis, mean = setting
        C, Q = self.C, self.pca_q
        P = self.Ht * self.Wt
        acc = [mean[c] for c in range(C)]
        base = 0 if j is None else (int(self.pca_group[int(j)]) if _SCALAR else
                                    dr.gather(mi.UInt32, self.pca_group, j)) * P
        for pix, tw in taps:
            if _SCALAR:
                val = basis @ self.pca_U[int(base + pix)]
                acc = [acc[c] + tw * float(val[c]) for c in range(C)]
                continue
            row = (base + pix) * Q
            u = [mi.Vector4f(dr.gather(self.pca_utype, self.pca_U, row + q)) for q in range(Q)]
            for c in range(C):
                val = dr.dot(u[0], basis[c][0])
                for q in range(1, Q):
                    val = val + dr.dot(u[q], basis[c][q])
                acc[c] = acc[c] + tw * val
        return acc

    def _build_lookup(self, n_theta, n_phi):
        s = self.btf.settings
        self.inv_cos = _as_array(1.0 / np.cos(np.radians(s[:, 2])))
        self.grid = None
        if self.interpolation == "quadrilinear":
            g = regular_grid_order(s)
            if g is None:
                raise ValueError("btf: quadrilinear interpolation needs a BTF on a full regular grid")
            self.grid = g
            self.grid_order = _as_array(g[2].astype(np.int32), np.int32)
            return
        if self.isotropic:
            ref, rot, refl = canonicalize(s)
        else:
            ref, rot, refl = s, np.zeros(len(s)), np.zeros(len(s), bool)
        self.table = build_neighbour_table(s, self.m, self.beta, self.isotropic, n_theta, n_phi)
        self.m = self.table.k
        # The four angles of each stored setting side by side: one packet gather per neighbour.
        self.s_angles = _as_array(np.radians(ref).astype(np.float32).reshape(-1))
        self.s_rot = _as_array(np.radians(rot))
        self.s_refl = _as_array(refl.astype(np.float32))
        self.cand = _as_array(self.table.cand.reshape(-1).astype(np.int32), np.int32)

    def table_bytes(self) -> int:
        """Bytes of lookup structures besides the texels."""
        if self.grid is not None:
            return int(self.grid[2].nbytes // 2)
        return int(self.table.cand.nbytes + 7 * 4 * self.N)

    # -- directions → (image index, weight, uv transform) ---------------
    def _angles(self, w):
        theta = dr.acos(dr.clip(w.z, -1.0, 1.0))
        phi = dr.atan2(w.y, w.x)
        return theta, phi

    def _neighbours(self, wv, wl):
        """List of (index, weight, rot, mirror) with ``rot``/``mirror`` mapping query uv to image uv."""
        tv, pv = self._angles(wv)
        tl, pl = self._angles(wl)
        if self.grid is not None:
            return self._quadrilinear(tv, pv, tl, pl)
        two_pi = 2.0 * math.pi
        wrap = lambda a: a - two_pi * dr.round(a / two_pi)  # noqa: E731
        if self.isotropic:
            rel = wrap(pv - pl)
            q_refl = rel < 0.0
            qpv, qlp = dr.abs(rel), 0.0 * pl
        else:
            qpv, qlp = pv, pl
        t = self.table
        itv = dr.clip(dr.floor(tv * (_DEG / 90.0 * t.n_theta)), 0, t.n_theta - 1)
        itl = dr.clip(dr.floor(tl * (_DEG / 90.0 * t.n_theta)), 0, t.n_theta - 1)
        lo, hi = t.phi_view_range
        fv = dr.floor((qpv * _DEG - lo) / (hi - lo) * t.n_phi_view)
        ipv = dr.clip(fv, 0, t.n_phi_view - 1) if self.isotropic else fv - t.n_phi_view * dr.floor(fv / t.n_phi_view)
        fl = dr.floor((qlp * _DEG + 180.0) / 360.0 * t.n_phi_light)
        ipl = fl - t.n_phi_light * dr.floor(fl / t.n_phi_light)
        cell = ((itv * t.n_phi_view + ipv) * t.n_theta + itl) * t.n_phi_light + ipl
        cell = mi.UInt32(cell) if not _SCALAR else int(cell)
        k_fac = self.beta / (1.0 + self.beta)
        chosen = []
        for k in range(self.m):
            j = int(self.cand[cell * self.m + k]) if _SCALAR else dr.gather(mi.UInt32, self.cand, cell * self.m + k)
            if _SCALAR:
                svt, svp, slt, slp = (float(x) for x in self.s_angles[4 * j:4 * j + 4])
            else:
                a = dr.gather(mi.Vector4f, self.s_angles, j)
                svt, svp, slt, slp = a.x, a.y, a.z, a.w
            dth = (tv - svt) ** 2 + self.beta * (tl - slt) ** 2
            if self.isotropic:
                # Eq. 7 on canonical settings: relative azimuths, with the reflected option.
                d0 = wrap(qpv - svp)
                d1 = wrap(-qpv - svp)
                use1 = dr.abs(d1) < dr.abs(d0)
                dd = dr.select(use1, d1, d0)
                chosen.append((dr.sqrt(dth + k_fac * dd * dd), j, use1))
            else:
                dv = wrap(pv - svp)
                dl = wrap(pl - slp)
                chosen.append((dr.sqrt(dth + dv * dv + self.beta * dl * dl), j, False))
        dmin = chosen[0][0]
        for d, _, _ in chosen[1:]:
            dmin = dr.minimum(dmin, d)
        ws = [dr.exp(-self.gamma * (d - dmin)) for d, _, _ in chosen]
        total = ws[0]
        for w in ws[1:]:
            total = total + w  # not +=: that would alter ws[0] in place
        out = []
        for (d, j, a), w in zip(chosen, ws):
            if self.rotate_texels:
                # query uv → canonical (rotate by -φl, mirror if reflected) → image i's frame.
                rot_q = -pl
                mir = dr.select(q_refl, 1.0, 0.0)
                mir = dr.select(a, 1.0 - mir, mir)
                out.append((j, w / total, (rot_q, mir, _gather(self.s_rot, j), _gather(self.s_refl, j))))
            else:
                out.append((j, w / total, None))
        return out

    def _quadrilinear(self, tv, pv, tl, pl):
        nt, npf, _ = self.grid
        out = []

        def theta_bracket(t):
            f = t * (_DEG / 90.0 * nt) - 0.5
            i0 = dr.clip(dr.floor(f), 0, nt - 1)
            i1 = dr.minimum(i0 + 1, nt - 1)
            w = dr.clip(f - i0, 0.0, 1.0)
            return ((i0, 1.0 - w), (i1, w))

        def phi_bracket(p):
            f = (p * _DEG) / (360.0 / npf)
            fl = dr.floor(f)
            w = f - fl
            i0 = fl - npf * dr.floor(fl / npf)
            i1 = dr.select(i0 + 1 >= npf, 0.0 * i0, i0 + 1)
            return ((i0, 1.0 - w), (i1, w))

        for a, wa in theta_bracket(tv):
            for b, wb in phi_bracket(pv):
                for c, wc in theta_bracket(tl):
                    for d, wd in phi_bracket(pl):
                        g = ((a * npf + b) * nt + c) * npf + d
                        g = int(g) if _SCALAR else mi.UInt32(g)
                        j = int(self.grid_order[g]) if _SCALAR else dr.gather(mi.UInt32, self.grid_order, g)
                        out.append((j, wa * wb * wc * wd, None))
        return out

    # -- texels ------------------------------------------------------------
    def _uv(self, si):
        m = self.uv_matrix
        u = m[0] * si.uv.x + m[1] * si.uv.y + m[2]
        v = m[3] * si.uv.x + m[4] * si.uv.y + m[5]
        return u, v

    def _taps(self, u, v):
        """Texel indices and weights of the filter at uv (wrapping); shared by all images."""
        W, H = self.Wt, self.Ht
        x = (u - dr.floor(u)) * W - 0.5
        y = (v - dr.floor(v)) * H - 0.5
        if self.filter == "nearest":
            taps = [(dr.round(x), dr.round(y), 1.0)]
        else:
            x0, y0 = dr.floor(x), dr.floor(y)
            fx, fy = x - x0, y - y0
            taps = [(x0, y0, (1 - fx) * (1 - fy)), (x0 + 1, y0, fx * (1 - fy)),
                    (x0, y0 + 1, (1 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)]
        out = []
        for tx, ty, tw in taps:
            tx = tx - W * dr.floor(tx / W)
            ty = ty - H * dr.floor(ty / H)
            pix = ty * W + tx
            out.append((int(pix) if _SCALAR else mi.UInt32(pix), tw))
        return out

    def _fetch(self, j, taps):
        """Colour (list of C values) of image ``j`` filtered with ``taps``."""
        H, W, C = self.Ht, self.Wt, self.C
        if self.compressed:
            return self._pca_reconstruct(self._pca_setting([(j, 1.0)]), taps, j if self.pca_groups > 1 else None)
        acc = [0.0] * C
        for pix, tw in taps:
            if C == 3 and not _SCALAR:
                # One packet gather of the three half-float channels of a texel.
                px = dr.gather(self.texel3_type, self.texels, j * (H * W) + pix)
                vals = [mi.Float(px.x), mi.Float(px.y), mi.Float(px.z)]
            else:
                base = (j * (H * W) + pix) * C
                vals = [_gather(self.texels, base + c) for c in range(C)]
            for c in range(C):
                acc[c] = acc[c] + tw * vals[c]
        return acc

    def _lookup(self, si, wv, wl, active):
        u, v = self._uv(si)
        # BTF frame: x along +u (columns), y toward -v (image rows run down).  Mitsuba's
        # shading frame has t = n x s, which points along +dp/dv on some meshes: mirror y there.
        flip = dr.dot(si.sh_frame.t, si.dp_dv) > 0
        wv = mi.Vector3f(wv.x, dr.select(flip, -wv.y, wv.y), wv.z)
        wl = mi.Vector3f(wl.x, dr.select(flip, -wl.y, wl.y), wl.z)
        if self.stochastic:
            return self._lookup_stochastic(si, u, v, wv, wl)
        acc = [0.0] * self.C
        shared = None
        pca_shared = []
        for j, w, xf in self._neighbours(wv, wl):
            if xf is None and self.compressed and self.pca_groups == 1:
                pca_shared.append((j, w * _gather(self.inv_cos, j)))
                continue
            if xf is None:
                shared = shared or self._taps(u, v)
                taps = shared
            else:
                taps = self._taps(*self._transform_uv(u, v, *xf))
            vals = self._fetch(j, taps)
            # Each image divided by its own light cosine (module doc).
            w = w * _gather(self.inv_cos, j)
            for c in range(self.C):
                acc[c] = acc[c] + w * vals[c]
        if pca_shared:
            vals = self._pca_reconstruct(self._pca_setting(pca_shared), self._taps(u, v))
            acc = [a + b for a, b in zip(acc, vals)]
        return self._colour(acc, dr.maximum(wl.z, 0.0))

    def _colour(self, acc, scale):
        if _MONO:
            val = acc[0] if self.C == 1 else 0.212671 * acc[0] + 0.715160 * acc[1] + 0.072169 * acc[2]
            return mi.Color1f(val * scale)
        if self.C == 1:
            return mi.Color3f(acc[0] * scale)
        return mi.Color3f(acc[0] * scale, acc[1] * scale, acc[2] * scale)

    def _lookup_stochastic(self, si, u, v, wv, wl):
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
        for k, (j, w, xf) in enumerate(self._neighbours(wv, wl)):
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
        W, H = self.Wt, self.Ht
        x = (u - dr.floor(u)) * W - 0.5
        y = (v - dr.floor(v)) * H - 0.5
        if self.filter == "bilinear":
            x, y = dr.floor(x + xu), dr.floor(y + xv)  # x0 + 1 with probability frac(x)
        else:
            x, y = dr.round(x), dr.round(y)
        x = x - W * dr.floor(x / W)
        y = y - H * dr.floor(y / H)
        vals = self._fetch(j, [(mi.UInt32(y * W + x), 1.0)])
        return self._colour(vals, _gather(self.inv_cos, j) * dr.maximum(wl.z, 0.0))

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
        val = self._lookup(si, wv, wl, ok)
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
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection) if not _SCALAR else int(mi.BSDFFlags.DiffuseReflection)
        bs.sampled_component = mi.UInt32(0) if not _SCALAR else 0
        ok = active & (si.wi.z > 0) & (bs.pdf > 0)
        value = self.eval(ctx, si, wo, ok)
        weight = dr.select(ok & (bs.pdf > 0), value / dr.maximum(bs.pdf, 1e-12), 0.0)
        bs.pdf = dr.select(ok, bs.pdf, 0.0)
        return bs, weight

    def traverse(self, callback):
        callback.put("gamma", self.gamma, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return (f"BTFBSDF[filename={self.filename!r}, settings={self.N}, texels={self.Wt}x{self.Ht}x{self.C}, "
                f"interpolation={self.interpolation}, m={self.m}, isotropic={self.isotropic}, "
                f"rotate_texels={self.rotate_texels}, filter={self.filter}]")
