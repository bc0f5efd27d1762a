"""Geometry: torch only. Cameras, quaternions, icospheres, subdivision, Laplacians, UVs."""

from pipeline.geometry.camera import (
    crop_camera,
    flip_camera,
    ndc_to_pixel,
    pixel_camera_to_ndc,
    pixel_centers,
    pixel_to_ndc,
    project,
    project_pixel_camera,
)
from pipeline.geometry.checks import check_shape
from pipeline.geometry.icosphere import icosphere
from pipeline.geometry.laplacian import (
    cot_laplacian,
    laplacian_smoothing_loss,
    uniform_laplacian,
)
from pipeline.geometry.quaternion import (
    hamilton_product,
    matrix_to_quaternion,
    quaternion_conjugate,
    quaternion_from_euler,
    quaternion_geodesic,
    quaternion_to_euler,
    quaternion_to_matrix,
    wrap_angle,
)
from pipeline.geometry.subdivide import mesh_edges, subdivide, subdivision_topology
from pipeline.geometry.uv import bary_to_sphere_uv, face_texel_uvs, sphere_uv

__all__ = [
    "bary_to_sphere_uv",
    "check_shape",
    "cot_laplacian",
    "crop_camera",
    "face_texel_uvs",
    "flip_camera",
    "hamilton_product",
    "icosphere",
    "laplacian_smoothing_loss",
    "matrix_to_quaternion",
    "mesh_edges",
    "ndc_to_pixel",
    "pixel_camera_to_ndc",
    "pixel_centers",
    "pixel_to_ndc",
    "project",
    "project_pixel_camera",
    "quaternion_conjugate",
    "quaternion_from_euler",
    "quaternion_geodesic",
    "quaternion_to_euler",
    "quaternion_to_matrix",
    "sphere_uv",
    "subdivide",
    "subdivision_topology",
    "uniform_laplacian",
    "wrap_angle",
]
