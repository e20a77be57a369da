"""Mitsuba rendering of height fields: templates (paper Sec. 6.1) and ground-truth captures; an independent numpy renderer (:mod:`.independent`) for tests and benchmarks."""

from .renderer import HeightFieldRenderer, auto_border, view_plane_axes
from .heightfield import heightfield_mesh, heightfield_arrays, albedo_texture

__all__ = ['HeightFieldRenderer', 'auto_border', 'view_plane_axes', 'heightfield_mesh', 'heightfield_arrays', 'albedo_texture']
