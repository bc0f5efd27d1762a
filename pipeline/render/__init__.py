"""Rendering: the differentiable soft rasterizer, the exact z-buffer one, turntables.

``rasterize`` (soft, SoftRas) and ``exact`` (hard) share ``inputs`` (call checks) and
``pairs`` (sparse face/pixel enumeration); ``texture`` samples the UV texture,
``turntable`` renders canonical shapes for figures and previews.
"""

from pipeline.render.exact import ExactRasterOutput, rasterize_exact
from pipeline.render.pairs import cutoff_radius, face_pixel_pairs
from pipeline.render.rasterize import (
    RasterOutput,
    SoftRasterizer,
    render_sigma,
    soft_rasterize,
)
from pipeline.render.texture import face_sphere_uv_colors, sample_texture
from pipeline.render.turntable import render_turntable

__all__ = [
    "ExactRasterOutput",
    "RasterOutput",
    "SoftRasterizer",
    "cutoff_radius",
    "face_pixel_pairs",
    "face_sphere_uv_colors",
    "rasterize_exact",
    "render_sigma",
    "render_turntable",
    "sample_texture",
    "soft_rasterize",
]
