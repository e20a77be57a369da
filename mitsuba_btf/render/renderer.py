"""Batched rendering of a height field under view/light settings.

Radiometric convention (the one place it is written down)
----------------------------------------------------------
A stored image value is the **outgoing radiance** toward the view direction
under a **directional light of unit irradiance** (measured on a plane normal
to the light direction).  A flat Lambertian surface of albedo ρ therefore
has the value ``ρ · cos θ_light / π``.  BTF files and the ``btf`` BSDF rely on
this: the stored value already contains the cosine of the light.

Image planes
------------
``plane="surface"`` (default, *rectified*): pixel ``(col, row)`` is the
radiance along the ray that meets the mean plane ``z = 0`` at the texel's
point ``(col + 0.5, H - row - 0.5, 0)`` coming from the view direction, i.e.
the orthographic image back-projected onto the surface plane.  All images of
one height field line up texel for texel whatever the view; where the surface
rises above the mean plane the parallax of the relief shows, as in a real
rectified capture.

``plane="view"`` (foreshortened): the orthographic image in the view's image
plane.  Its axes are the material x/y axes carried into the image plane by the
minimal rotation that takes +z to the view, so a surface offset ``(dx, dy)``
appears at ``R(φ) diag(cos θ, 1) R(-φ) (dx, dy)`` about the patch centre (a
compression by ``cos θ`` along the view azimuth).  Frontal views give the same
image in both planes.  :mod:`mitsuba_btf.warp` converts between the two.

Batching
--------
The scene is built once; each setting updates the emitter through
``mi.traverse`` and passes the view as opaque drjit values, so all settings
run one compiled kernel (``HeightFieldRenderer.kernel_stats`` counts compiles).
"""

from __future__ import annotations

import math

import numpy as np

from ..directions import angles_to_vector
from .heightfield import albedo_texture, heightfield_mesh


def auto_border(height: np.ndarray, max_theta_deg: float = 81.0, view_plane: bool = False) -> int:
    """Texels of periodic extension so that rays up to ``max_theta_deg`` stay on surface.

    Covers the horizontal run of view and shadow rays across the relief and,
    with ``view_plane``, the wider footprint of a foreshortened view image
    (``W / cos θ`` along the azimuth).  Capped at one patch (three for view planes).
    """
    h = np.asarray(height)
    t = math.radians(min(max_theta_deg, 85.0))
    rng = float(h.max() - h.min()) + 1.0
    need = rng * math.tan(t) + 2
    cap = max(h.shape)
    if view_plane:
        need += 0.5 * max(h.shape) * (1.0 / math.cos(t) - 1.0)
        cap *= 3
    return int(min(math.ceil(need), cap))


def view_plane_axes(view_theta_deg: float, view_phi_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal image-plane axes (right, up) of the ``plane="view"`` convention, world vectors."""
    t, p = math.radians(view_theta_deg), math.radians(view_phi_deg)
    t1 = np.array([math.cos(t) * math.cos(p), math.cos(t) * math.sin(p), -math.sin(t)])
    t2 = np.array([-math.sin(p), math.cos(p), 0.0])
    ex = math.cos(p) * t1 - math.sin(p) * t2
    ey = math.sin(p) * t1 + math.cos(p) * t2
    return ex, ey


class HeightFieldRenderer:
    """Render one height field under many settings with one compiled kernel.

    Parameters
    ----------
    height : ndarray ``(H, W)``
        Heights, pixel-spacing units.
    albedo : ndarray ``(H, W)`` or ``(H, W, 3)``, optional
        Linear albedo mapped onto ``bsdf[albedo_key]``.
    bsdf : dict, optional
        Mitsuba BSDF dict (default ``diffuse``).
    albedo_key : str
        BSDF parameter that receives the albedo texture (``reflectance`` for
        ``diffuse``, ``diffuse_reflectance`` for ``plastic``/``roughplastic``).
    border : int or "auto"
        Periodic extension (texels); ``"auto"`` covers rays up to ``max_theta_deg``.
    view_plane : bool
        Size the automatic border for ``plane="view"`` images too.
    max_depth : int
        Longest path in segments, as Mitsuba's ``path`` integrator counts
        (2 = direct light only, 3 = one interreflection bounce).
    shadows, interreflection : bool
        Ablation switches: ``shadows=False`` drops the light's visibility test
        (no cast shadows); ``interreflection=False`` means ``max_depth = 2``.
    spp : int
        Samples per pixel (jittered over the pixel footprint).
    indirect_every : int
        Every n-th sample of a pixel continues the path past the first
        vertex, with weight n (unbiased stratified splitting; 1 = all do).
    extend : ``"wrap"`` | ``"lowest"``
        How the border continues the height field
        (:data:`~mitsuba_btf.render.heightfield.EXTENSIONS`).
    normals : ndarray ``(H, W, 3)``, optional
        Shading normals in place of the height field's own
        (:func:`~mitsuba_btf.render.heightfield.heightfield_arrays`).
    """

    def __init__(self, height, albedo=None, bsdf: dict | None = None, albedo_key: str = "reflectance",
                 border="auto", max_depth: int = 3, shadows: bool = True, interreflection: bool = True,
                 spp: int = 16, max_theta_deg: float = 81.0, indirect_every: int = 4,
                 view_plane: bool = False, extend: str = "wrap", normals: np.ndarray | None = None):
        import mitsuba as mi
        self.height = np.asarray(height, dtype=np.float32)
        self.H, self.W = self.height.shape
        self.shadows = shadows
        self.interreflection = interreflection
        self.spp = int(spp)
        self.indirect_every = max(1, int(indirect_every))
        self.border = (auto_border(self.height, max_theta_deg, view_plane) if border == "auto"
                       else int(border))
        b = dict(bsdf) if bsdf is not None else {"type": "diffuse"}
        if albedo is not None:
            b[albedo_key] = albedo_texture(albedo)
        self.extend = extend
        self.mesh = heightfield_mesh(self.height, b, self.border, extend=extend, normals=normals)
        if max_depth < 2:
            raise ValueError("max_depth must be >= 2 (camera ray + one light path segment)")
        self.max_depth = int(max_depth)
        self.zmax = float(self.height.max())
        self.vectorized = not mi.variant().startswith("scalar")
        scene = {
            "type": "scene",
            "heightfield": self.mesh,
            "light": {"type": "directional", "direction": [0.0, 0.0, -1.0],
                      "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
        }
        if not self.vectorized:
            if not shadows:
                raise ValueError("shadows=False needs a vectorized (llvm/cuda) variant")
            scene["sensor"] = {
                "type": "orthographic", "near_clip": 1e-4, "far_clip": 1e7,
                "to_world": self._sensor_to_world(0.0, 0.0, "surface"),
                "film": {"type": "hdrfilm", "width": self.W, "height": self.H, "pixel_format": "rgb",
                         "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": self.spp}}
            scene["integrator"] = {"type": "path", "max_depth": self.max_depth if interreflection else 2}
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)
        self.sampler = mi.load_dict({"type": "independent"})
        self.kernel_stats = {"launches": 0, "compiled": 0}

    # -- one setting ---------------------------------------------------------
    def _set_light(self, light_theta, light_phi):
        import mitsuba as mi
        L = angles_to_vector(light_theta, light_phi)
        up = [0.0, 0.0, 1.0] if abs(L[2]) < 0.999 else [1.0, 0.0, 0.0]
        # The emitter's local +z is the propagation direction: -L.
        self.params["light.to_world"] = mi.ScalarTransform4f().look_at(
            origin=[0.0, 0.0, 0.0], target=(-L).tolist(), up=up)
        self.params.update()
        return L

    def ray_frame(self, view_theta, view_phi, plane):
        """Affine ray frame of a view: film point ``(a, b)`` (pixels, x right, y up from the
        bottom-left corner) starts at ``o0 + a ex + b ey`` and travels along ``-V``.

        Returns ``o0, ex, ey, V`` as numpy 3-vectors; ``o0`` lies above all geometry.
        """
        V = angles_to_vector(view_theta, view_phi)
        if plane == "surface":
            ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
            corner = np.zeros(3)
        elif plane == "view":
            ex, ey = view_plane_axes(view_theta, view_phi)
            corner = np.array([self.W / 2.0, self.H / 2.0, 0.0]) - ex * self.W / 2.0 - ey * self.H / 2.0
        else:
            raise ValueError(f"plane must be 'surface' or 'view', got {plane!r}")
        # Lowest point of the film's plane through the patch, lifted above the relief.
        zlow = min(0.0, corner[2], corner[2] + ex[2] * self.W, corner[2] + ey[2] * self.H,
                   corner[2] + ex[2] * self.W + ey[2] * self.H)
        t0 = (self.zmax + 1.0 - zlow) / V[2]
        return corner + V * t0, ex, ey, V

    def _rays(self, view_theta, view_phi, plane, spp):
        import drjit as dr
        import mitsuba as mi
        o0, ex, ey, V = self.ray_frame(view_theta, view_phi, plane)
        n = self.H * self.W * spp
        idx = dr.arange(mi.UInt32, n)
        texel, lane = idx // spp, idx % spp
        # The pixel's samples are jittered in a kx × ky grid of strata (kx the
        # largest divisor of spp up to √spp): unbiased, and the footprint's
        # integral converges faster than with independent positions.
        kx = max(d for d in range(1, math.isqrt(spp) + 1) if spp % d == 0)
        ky = spp // kx
        a = mi.Float(texel % self.W) + (mi.Float(lane % kx) + self.sampler.next_1d()) / kx
        b = mi.Float(self.H) - (mi.Float(texel // self.W) + (mi.Float(lane // kx) + self.sampler.next_1d()) / ky)
        # Opaque: a new setting changes values, not the kernel.
        o = (dr.opaque(mi.Point3f, o0.tolist()) + dr.opaque(mi.Vector3f, ex.tolist()) * a
             + dr.opaque(mi.Vector3f, ey.tolist()) * b)
        return mi.RayDifferential3f(o, -dr.opaque(mi.Vector3f, V.tolist()))

    def _sensor_to_world(self, view_theta, view_phi, plane):
        """The same rays as :meth:`ray_frame` as an ``orthographic`` sensor's (affine) to_world.

        Mitsuba's orthographic camera maps film x in [0, 1] to local x in
        [1, -1] and film y (down) to local y in [1/aspect, -1/aspect], and
        shoots along local +z; the columns below carry those onto the frame.
        """
        import mitsuba as mi
        o0, ex, ey, V = self.ray_frame(view_theta, view_phi, plane)
        M = np.eye(4)
        M[:3, 0] = -ex * self.W / 2.0
        M[:3, 1] = ey * self.W / 2.0
        M[:3, 2] = -V
        M[:3, 3] = o0 + ex * self.W / 2.0 + ey * self.H / 2.0
        return mi.ScalarTransform4f(M.tolist())

    def render(self, setting, plane: str = "surface", channels: str = "rgb", spp: int | None = None,
               seed: int = 0) -> np.ndarray:
        """Render one setting.

        Parameters
        ----------
        setting : array_like ``(4,)``
            ``[view θ, view φ, light θ, light φ]``, degrees.
        plane : ``"surface"`` | ``"view"``
            Rectified or foreshortened image (module doc).
        channels : ``"rgb"`` | ``"gray"``
            Gray is Mitsuba's luminance of the RGB result.
        seed : int
            Sampler seed (the image is deterministic for a given seed).

        Returns
        -------
        ndarray ``(H, W, 3)`` or ``(H, W)``, float32 radiance (module doc).
        """
        import drjit as dr
        import mitsuba as mi
        vt, vp, lt, lp = (float(x) for x in setting)
        if not (0 <= vt < 90 and 0 <= lt < 90):
            raise ValueError(f"setting {list(setting)}: polar angles must be in [0, 90) degrees")
        spp = self.spp if spp is None else int(spp)
        L = self._set_light(lt, lp)
        if not self.vectorized:
            return self._render_scalar(vt, vp, plane, channels, spp, seed)
        n = self.H * self.W * spp
        self.sampler.seed(dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF), n)
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            ray = self._rays(vt, vp, plane, spp)
            rgb = self._trace(ray, L, self._carries(n, spp, seed))
            if channels == "gray":
                val = mi.luminance(mi.Color3f(rgb))
            elif channels == "rgb":
                val = mi.Color3f(rgb)
            else:
                raise ValueError(f"channels must be 'rgb' or 'gray', got {channels!r}")
            # One kernel for all channels; reducing unevaluated channels one by
            # one would trace every path once per channel.
            dr.eval(val)
            out = dr.block_sum(val, spp) / spp if spp > 1 else val
            dr.eval(out)
            hist = dr.kernel_history()
        for h in hist:
            if h.get("type") == dr.KernelType.JIT:
                self.kernel_stats["launches"] += 1
                if not h.get("cache_hit", False):
                    self.kernel_stats["compiled"] += 1
        a = out.numpy() if channels == "gray" else np.stack([c.numpy() for c in (out.x, out.y, out.z)], -1)
        shape = (self.H, self.W) if channels == "gray" else (self.H, self.W, 3)
        return np.asarray(a, dtype=np.float32).reshape(shape)

    def _render_scalar(self, vt, vp, plane, channels, spp, seed):
        # Scalar variants cannot run the wavefront tracer; Mitsuba's own C++
        # path tracer renders the same rays through an affine orthographic sensor.
        import mitsuba as mi
        self.params["sensor.to_world"] = self._sensor_to_world(vt, vp, plane)
        self.params.update()
        img = np.array(mi.render(self.scene, spp=spp, seed=int(seed)), dtype=np.float32)[..., :3]
        if channels == "gray":
            from ..io.images import to_gray
            return to_gray(img)
        if channels != "rgb":
            raise ValueError(f"channels must be 'rgb' or 'gray', got {channels!r}")
        return img

    def _carries(self, n: int, spp: int, seed: int):
        """Which samples carry the interreflection: one in ``indirect_every`` of each pixel's lanes.

        Which ones is a random phase per pixel and seed: the lanes are jittered
        in strata (:meth:`_rays`), and a fixed choice would gather the
        interreflection from the same part of every pixel.
        """
        import drjit as dr
        import mitsuba as mi
        idx = dr.arange(mi.UInt32, n)
        phase, _ = mi.sample_tea_32(idx // spp, dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF))
        k = self.indirect_every
        return (idx % spp + phase % k) % k == 0

    def _trace(self, ray, L, carries):
        """Radiance along ``ray`` under the unit directional light toward ``L``.

        The scene's only emitter is a delta light, which BSDF sampling can
        never hit, so the path tracer's estimator reduces to next-event
        estimation at each vertex: ``sum_k beta_k f_k(wi, L) V(L)``.  The
        depth loop is unrolled in Python: a straight-line kernel without the
        bookkeeping of a general symbolic loop (the cost that mattered here).
        """
        import drjit as dr
        import mitsuba as mi
        ctx = mi.BSDFContext()
        Lo = dr.opaque(mi.Vector3f, L.tolist())
        result = mi.Color3f(0.0)
        beta = mi.Color3f(1.0)
        active = mi.Bool(True)
        bounces = self.max_depth - 1 if self.interreflection else 1
        for k in range(bounces):
            si = self.scene.ray_intersect(ray, active)
            active &= si.is_valid()
            bsdf = si.bsdf(ray)
            wo = si.to_local(Lo)
            f = bsdf.eval(ctx, si, wo, active)
            if self.shadows:
                visible = ~self.scene.ray_test(si.spawn_ray(Lo), active)
                f = dr.select(visible, f, 0.0)
            result += dr.select(active, beta * mi.Color3f(f), 0.0)
            if k + 1 < bounces:
                if k == 0 and self.indirect_every > 1:
                    # Stratified splitting: every n-th sample of a pixel carries
                    # the interreflection, weighted by n (unbiased; the
                    # low-frequency indirect light needs fewer samples).
                    active &= carries
                    beta *= float(self.indirect_every)
                bs, w = bsdf.sample(ctx, si, self.sampler.next_1d(active), self.sampler.next_2d(active), active)
                beta *= mi.Color3f(w)
                active &= (bs.pdf > 0) & dr.any(beta != 0)
                ray = si.spawn_ray(si.to_world(bs.wo))
        return result
