"""Height field → ``mi.Mesh``.

Geometry convention
-------------------
A height field ``h`` of shape ``(H, W)`` holds heights in units of the pixel
spacing.  Texel ``(col, row)`` is the surface point
``(x, y, z) = (col + 0.5, H - row - 0.5, h[row, col])`` in the material frame
of :mod:`mitsuba_btf.directions` (x right, y up, z = normal), so the patch
covers ``[0, W] × [0, H]`` of the mean plane ``z = 0``.  Mesh vertices sit at
texel centres; texture coordinates are ``u = (col + 0.5) / W``,
``v = (row + 0.5) / H`` (Mitsuba's bitmap convention: v = 0 is the first,
top, row), so a bitmap of the albedo of the same shape lines up texel for
texel.  With ``border = B`` the field is extended periodically by B texels on
every side (coordinates and uv continue outside the patch, bitmaps wrap), so
that shadows and interreflection at the patch edge come from neighbouring
surface rather than from the void.

Shading normals are the height field's own normals,
:func:`mitsuba_btf.surface.normals_from_height` (central differences,
periodic like the border), set at the vertices and interpolated across the
triangles — the normals every other stage uses and the capture writes as
``truth/normals.exr``.  Mitsuba's ``recompute_vertex_normals`` (an
angle-weighted mean of the adjacent face normals) would shade with other
normals wherever the relief is steep at the pixel scale: 12.8° from these on
average on ``terrycloth``, 5° on ``plaster``.
"""

from __future__ import annotations

import numpy as np

from ..surface import normals_from_height


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two triangles per grid cell, counter-clockwise seen from +z (normals point up)."""
    idx = np.arange(rows * cols, dtype=np.uint32).reshape(rows, cols)
    a = idx[:-1, :-1].ravel()  # top-left (larger y)
    b = idx[1:, :-1].ravel()   # bottom-left
    c = idx[1:, 1:].ravel()    # bottom-right
    d = idx[:-1, 1:].ravel()   # top-right
    # Rows go down (y decreases), so (b, c, d) is counter-clockwise in the x-y plane.
    return np.stack([np.stack([b, c, d], 1), np.stack([b, d, a], 1)], 1).reshape(-1, 3)


#: How a height-field mesh is extended past the patch (its ``border``): periodically, or by a
#: flat floor at the field's lowest height, which casts no shadow onto the patch (a patch cut
#: from a photo, whose surroundings are not known).
EXTENSIONS = ("wrap", "lowest")


def heightfield_arrays(height: np.ndarray, border: int = 0, extend: str = "wrap", normals: np.ndarray | None = None):
    """Vertex positions, normals, texture coordinates and faces of a height-field mesh (numpy).

    ``extend`` fills the ``border``: one of :data:`EXTENSIONS`.  ``normals``
    ``(H, W, 3)``, optional, replace the height field's own as the vertex
    (shading) normals: a recovery's photometric normals keep detail that
    integrating them into heights smooths away, while the positions still
    cast the relief's shadows.

    Returns
    -------
    positions : ndarray ``(V, 3)`` float32
    normals : ndarray ``(V, 3)`` float32, unit, material frame
    texcoords : ndarray ``(V, 2)`` float32
    faces : ndarray ``(F, 3)`` uint32
    """
    h = np.asarray(height, dtype=np.float64)
    if h.ndim != 2 or min(h.shape) < 2:
        raise ValueError(f"height field must be a 2-D array of at least 2x2, got shape {h.shape}")
    H, W = h.shape
    b = int(border)
    if b < 0:
        raise ValueError("border must be >= 0")
    if extend not in EXTENSIONS:
        raise ValueError(f"extend must be one of {', '.join(EXTENSIONS)}, got {extend!r}")
    wrap = extend == "wrap"
    hp = h if not b else np.pad(h, b, mode="wrap") if wrap else np.pad(h, b, constant_values=h.min())
    rows = np.arange(-b, H + b)
    cols = np.arange(-b, W + b)
    cc, rr = np.meshgrid(cols, rows)
    pos = np.stack([cc + 0.5, H - rr - 0.5, hp], axis=-1).reshape(-1, 3).astype(np.float32)
    uv = np.stack([(cc + 0.5) / W, (rr + 0.5) / H], axis=-1).reshape(-1, 2).astype(np.float32)
    if normals is None:
        nrm = normals_from_height(h, periodic=wrap)
    else:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != (H, W, 3):
            raise ValueError(f"normals must have shape {(H, W, 3)}, got {nrm.shape}")
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
    if b and wrap:
        nrm = np.pad(nrm, ((b, b), (b, b), (0, 0)), mode="wrap")
    elif b:
        inner, nrm = nrm, np.concatenate([np.zeros(hp.shape + (2,)), np.ones(hp.shape + (1,))], axis=-1)
        nrm[b:b + H, b:b + W] = inner
    return pos, nrm.reshape(-1, 3), uv, _grid_faces(len(rows), len(cols))


def albedo_texture(albedo: np.ndarray, filter_type: str = "bilinear") -> dict:
    """A Mitsuba ``bitmap`` texture dict for an albedo map (linear, wraps around).

    Parameters
    ----------
    albedo : ndarray ``(H, W)`` or ``(H, W, 3)``, linear reflectance in [0, 1].
    """
    import mitsuba as mi
    a = np.asarray(albedo, dtype=np.float32)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(a)), "raw": True,
            "filter_type": filter_type, "wrap_mode": "repeat"}


def heightfield_mesh(height: np.ndarray, bsdf=None, border: int = 0, name: str = "heightfield",
                     extend: str = "wrap", normals: np.ndarray | None = None):
    """Build an ``mi.Mesh`` of a height field (see the module doc for the geometry).

    Parameters
    ----------
    height : ndarray ``(H, W)``
        Heights in pixel-spacing units.
    bsdf : dict or mi.BSDF, optional
        Any Mitsuba BSDF (a dict is loaded); default a 50 % ``diffuse``.  Use
        :func:`albedo_texture` to map an albedo onto one of its parameters.
    border : int
        Texels of extension on every side.
    extend : str
        How the border continues the field (:data:`EXTENSIONS`).
    normals : ndarray ``(H, W, 3)``, optional
        Vertex normals in place of the height field's (:func:`heightfield_arrays`).

    Returns
    -------
    mi.Mesh
        With the height field's normals as vertex normals (module doc) and
        texture coordinates.
    """
    pos, nrm, uv, faces = heightfield_arrays(height, border, extend, normals)
    return mesh_from_arrays(name, pos, nrm, uv, faces, {"type": "diffuse"} if bsdf is None else bsdf)


def mesh_from_arrays(name: str, positions, normals, texcoords, faces, bsdf):
    """An ``mi.Mesh`` of numpy arrays (as :func:`heightfield_arrays` returns them) with ``bsdf`` (dict or BSDF)."""
    import mitsuba as mi
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    mesh = mi.Mesh(name, len(positions), len(faces), props, has_vertex_normals=True, has_vertex_texcoords=True)
    p = mi.traverse(mesh)
    # Buffer types differ per variant (dynamic arrays even in scalar ones).
    p["vertex_positions"] = type(p["vertex_positions"])(np.ravel(positions))
    p["vertex_normals"] = type(p["vertex_normals"])(np.ravel(normals))
    p["vertex_texcoords"] = type(p["vertex_texcoords"])(np.ravel(texcoords))
    p["faces"] = type(p["faces"])(np.ravel(faces))
    p.update()
    return mesh
