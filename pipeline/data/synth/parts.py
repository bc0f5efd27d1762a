"""Mesh parts for the procedural shape families: primitives and assembly.

Every shape of the synthetic benchmark is a list of closed (watertight) :class:`Part`
meshes, each tagged with a colour ``slot`` ("body", "window", "wheel", ...). Parts
are simply concatenated (no booleans): a point is inside the shape when it is inside
any part (the winding number of the concatenation is then >= 1, so the evaluation's
``pipeline.metrics.voxel.voxelize_solid`` voxelises the union).

Topology is a function of the *calls* only: a primitive's faces depend on its
resolution arguments, never on the random proportions, so every instance of one
sub-type has the same faces and a sub-type can be rendered as one batch (the
rasterizer shares ``faces`` across the batch). The unit meshes are cached.

Canonical frame (the whole benchmark): x = left-right with the symmetry plane
x = 0, y DOWN (gravity along +y, an identity camera shows the object upright),
z = front-to-back with the FRONT toward -z (an identity camera, which looks along
+z, sees the front). :func:`normalise_parts` centres the bounding box at the origin
and scales its largest side to ``extent`` (0.9), inside [-0.5, 0.5]^3 like the
Pascal3D+ CAD models.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import trimesh

CANONICAL_EXTENT = 0.9  # largest bbox side of every normalised shape


@dataclass(frozen=True)
class Part:
    """One closed triangle mesh with outward (counter-clockwise) faces.

    Attributes:
        verts: (V, 3) float64, canonical frame.
        faces: (F, 3) int64, vertex indices.
        slot: colour slot name, looked up in the instance palette.
    """

    verts: np.ndarray
    faces: np.ndarray
    slot: str

    def moved(self, R: np.ndarray | None = None, t=(0.0, 0.0, 0.0)) -> Part:
        """``v -> R v + t``."""
        v = self.verts if R is None else self.verts @ np.asarray(R).T
        return Part(v + np.asarray(t, dtype=np.float64), self.faces, self.slot)


@dataclass(frozen=True)
class Shape:
    """An assembled shape.

    Attributes:
        verts: (V, 3) float64, all parts concatenated.
        faces: (F, 3) int64.
        face_slot: (F,) object array of slot names, per face.
        parts: the parts (same vertex order as ``verts``).
    """

    verts: np.ndarray
    faces: np.ndarray
    face_slot: np.ndarray
    parts: tuple[Part, ...]


# --------------------------------------------------------------------------- rotations
def rot_x(a: float) -> np.ndarray:
    """Rotation about +x by ``a`` radians (right-handed)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    """Rotation about +y by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    """Rotation about +z by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


Y_DOWN = rot_z(math.pi)  # y-up builder frame -> canonical y-down frame


def _frame_z_to(d: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the unit vector ``d`` (deterministic, no roll jumps)."""
    d = d / max(np.linalg.norm(d), 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    c = float(d @ z)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross(z, d)
    s = np.linalg.norm(axis)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


# ------------------------------------------------------------------------ unit meshes
@functools.cache
def _unit_box(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    for _ in range(subdiv):
        v, f = trimesh.remesh.subdivide(v, f)
    return _frozen(v, f)


@functools.cache
def _unit_sphere(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    return _frozen(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64))


@functools.cache
def _unit_cylinder(sections: int) -> tuple[np.ndarray, np.ndarray]:
    """Radius 1, height 1 along z, centred at the origin."""
    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    return _frozen(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64))


def _frozen(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(v, dtype=np.float64)
    f = np.ascontiguousarray(f, dtype=np.int64)
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def _quads(a, b, c, d, alt) -> np.ndarray:
    """Two triangles per quad a-b-c-d (same orientation), split a-c, or b-d where ``alt``.

    Splitting mirror-image quads along mirror-image diagonals keeps non-planar
    quads (lofts whose aspect ratio changes) exactly left-right symmetric.
    """
    t1 = np.where(alt[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(alt[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return np.concatenate([t1, t2])


@functools.cache
def _loft_faces(n_profile: int, n_stations: int, left: tuple[bool, ...]) -> np.ndarray:
    """Faces of a loft: rings of ``n_profile`` points, two fan caps at the ends.

    ``left[j]`` marks the profile edges (j, j+1) on the -x side, split along the
    other diagonal (see :func:`_quads`).
    """
    P, S = n_profile, n_stations
    faces = []
    j = np.arange(P)
    jn = (j + 1) % P
    alt = np.asarray(left, dtype=bool)
    for s in range(S - 1):
        faces.append(
            _quads(s * P + j, s * P + jn, (s + 1) * P + jn, (s + 1) * P + j, alt)
        )
    c0, c1 = S * P, S * P + 1  # cap centres
    faces.append(np.stack([np.full(P, c0), jn, j], 1))
    last = (S - 1) * P
    faces.append(np.stack([np.full(P, c1), last + j, last + jn], 1))
    f = np.concatenate(faces).astype(np.int64)
    f.setflags(write=False)
    return f


@functools.cache
def _torus_faces(n_major: int, n_minor: int, axis: str) -> np.ndarray:
    i = np.arange(n_major)[:, None].repeat(n_minor, 1).ravel()
    j = np.arange(n_minor)[None, :].repeat(n_major, 0).ravel()
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    # the side of x = 0 each quad lies on, for a torus centred on the mirror plane
    if axis == "x":  # x = the tube's axial coordinate, sin(minor angle)
        left = np.sin(2 * np.pi * (j + 0.5) / n_minor) < 0
    else:  # x = cos(major angle)
        left = np.cos(2 * np.pi * (i + 0.5) / n_major) < 0
    f = _quads(a, b, c, d, left).astype(np.int64)
    f.setflags(write=False)
    return f


# ------------------------------------------------------------------------- primitives
def box(center, size, slot: str, R=None, subdiv: int = 1) -> Part:
    """Axis-aligned box of ``size`` (3,), optionally rotated by ``R`` about its centre."""
    v, f = _unit_box(subdiv)
    v = v * np.asarray(size, dtype=np.float64)
    return Part(v, f, slot).moved(R, center)


def ellipsoid(center, radii, slot: str, R=None, subdiv: int = 2) -> Part:
    """Ellipsoid with semi-axes ``radii`` (3,), rotated by ``R``, at ``center``."""
    v, f = _unit_sphere(subdiv)
    return Part(v * np.asarray(radii, dtype=np.float64), f, slot).moved(R, center)


def cylinder(p0, p1, radius, slot: str, sections: int = 16, radius2=None) -> Part:
    """Cylinder between two points; ``radius2`` makes the cross-section elliptic.

    The first cross-section axis is chosen deterministically from the direction.
    """
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    d = p1 - p0
    L = float(np.linalg.norm(d))
    v, f = _unit_cylinder(sections)
    r2 = radius if radius2 is None else radius2
    v = v * np.array([radius, r2, max(L, 1e-6)])
    return Part(v, f, slot).moved(_frame_z_to(d), 0.5 * (p0 + p1))


def loft(profile, stations, slot: str, axis: str = "z") -> Part:
    """Sweep a closed 2-D profile along an axis through scaled, offset stations.

    Each station ``(a, su, sv, ou, ov)`` places the profile point ``(u, v)`` at
    ``(su * u + ou, sv * v + ov)`` in the cross-section plane and at ``a`` along the
    axis; the two end rings are closed by fans around their centroids. With a convex
    (or centroid-star-shaped) profile and positive scales the mesh is closed and its
    topology depends only on the numbers of points and stations.

    Args:
        profile: (P, 2) float, the cross-section polygon (any orientation).
        stations: (S, 5) float, increasing ``a``; a zero scale makes a pointed end.
        slot: colour slot.
        axis: "z": (u, v, a) -> (x, y, z); "y": (u, a, v) -> (x, y, z), a vertical
            sweep with the profile in the x-z plane; "x": (a, v, u) -> (x, y, z).

    Returns:
        The part, faces oriented outward.
    """
    prof = np.asarray(profile, np.float64)
    st = np.asarray(stations, np.float64)
    P, S = len(prof), len(st)
    u = st[:, None, 1] * prof[None, :, 0] + st[:, None, 3]  # (S, P)
    w = st[:, None, 2] * prof[None, :, 1] + st[:, None, 4]  # (S, P)
    a = np.broadcast_to(st[:, None, 0], (S, P))
    rings = np.stack([u, w, a], -1).reshape(S * P, 3)
    cu = st[:, 1] * prof[:, 0].mean() + st[:, 3]
    cw = st[:, 2] * prof[:, 1].mean() + st[:, 4]
    caps = np.stack([cu[[0, -1]], cw[[0, -1]], st[[0, -1], 0]], -1)
    verts = np.concatenate([rings, caps])  # (S*P + 2, 3) in (u, v, a)
    # edges on the -x side (u maps to x for the "z" and "y" sweeps)
    left = (
        tuple(bool(v) for v in (prof[:, 0] + np.roll(prof[:, 0], -1)) < 0)
        if axis != "x"
        else ((False,) * P)
    )
    faces = _loft_faces(P, S, left)
    # orientation: ring order and axis mapping decide it; fix with the signed area
    area = 0.5 * np.sum(
        prof[:, 0] * np.roll(prof[:, 1], -1) - np.roll(prof[:, 0], -1) * prof[:, 1]
    )
    flip = area < 0
    if axis == "z":
        xyz = verts
    elif axis == "y":
        xyz = verts[:, [0, 2, 1]]
        flip = not flip
    elif axis == "x":
        xyz = verts[:, [2, 1, 0]]
        flip = not flip
    else:
        raise ValueError(f"axis: expected 'x', 'y' or 'z', got {axis!r}")
    if flip:
        faces = faces[:, ::-1]
    return Part(np.ascontiguousarray(xyz), np.ascontiguousarray(faces), slot)


def lathe(
    radii, heights, slot: str, sections: int = 20, center=(0.0, 0.0, 0.0)
) -> Part:
    """Surface of revolution about the vertical (y) axis, closed at both ends.

    Args:
        radii: (S,) float radius at each station; the ends are closed by flat
            fans, so a 0 end radius is a (1e-4 wide) point.
        heights: (S,) float y of each station, increasing.
        slot: colour slot.
        sections: points around the axis.
        center: where the axis passes (x, z) and the y offset.
    """
    t = 2 * np.pi * np.arange(sections) / sections
    circle = np.stack([np.cos(t), np.sin(t)], 1)
    r = np.maximum(np.asarray(radii, np.float64), 1e-4)  # no duplicate pole rings
    h = np.asarray(heights, np.float64)
    st = np.stack([h, r, r, np.zeros_like(r), np.zeros_like(r)], 1)
    return loft(circle, st, slot, axis="y").moved(None, center)


def extrude(
    polygon,
    depth: float,
    slot: str,
    axis: str = "x",
    offset: float = 0.0,
    segments: int = 1,
) -> Part:
    """Extrude a convex 2-D polygon symmetrically along ``axis``.

    Args:
        polygon: (P, 2) float. For axis "x" the points are (z, y) (a side profile);
            for "y" they are (x, z) (a plan); for "z" (x, y) (a front view).
        depth: total thickness along ``axis``, centred at ``offset``.
        slot: colour slot.
        axis: the extrusion axis.
        offset: centre along the axis.
        segments: rings along the extrusion (for finer per-face textures).
    """
    poly = np.asarray(polygon, np.float64)
    a = offset + depth * (np.linspace(0, 1, segments + 1) - 0.5)
    st = np.stack(
        [a, np.ones_like(a), np.ones_like(a), np.zeros_like(a), np.zeros_like(a)], 1
    )
    if axis == "x":
        return loft(poly, st, slot, axis="x")  # loft x: (a, v, u) = (x, y, z)
    if axis == "y":
        return loft(poly, st, slot, axis="y")
    return loft(poly, st, slot, axis="z")


def torus(
    center,
    major: float,
    minor: float,
    slot: str,
    axis: str = "x",
    n_major: int = 20,
    n_minor: int = 8,
    minor_scale=(1.0, 1.0),
) -> Part:
    """Torus (a tyre) around ``axis`` through ``center``.

    ``minor_scale`` = (radial, axial) stretches the tube cross-section.
    """
    i = 2 * np.pi * np.arange(n_major) / n_major
    j = 2 * np.pi * np.arange(n_minor) / n_minor
    I, J = np.meshgrid(i, j, indexing="ij")
    rr = major + minor * minor_scale[0] * np.cos(J)
    # local frame: tube around the local z axis, ring in the local x-y plane
    local = np.stack(
        [rr * np.cos(I), rr * np.sin(I), minor * minor_scale[1] * np.sin(J)], -1
    )
    local = local.reshape(-1, 3)
    faces = _torus_faces(n_major, n_minor, axis)
    R = {"z": np.eye(3), "x": rot_y(np.pi / 2), "y": rot_x(np.pi / 2)}[axis]
    part = Part(local, faces, slot).moved(R, center)
    if _signed_volume(part.verts, part.faces) < 0:
        part = Part(part.verts, np.ascontiguousarray(part.faces[:, ::-1]), slot)
    return part


def capsule(
    p0, p1, radius: float, slot: str, sections: int = 14, rings: int = 4
) -> Part:
    """Cylinder with hemispherical ends between two points."""
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    d = p1 - p0
    L = float(np.linalg.norm(d))
    th = np.linspace(0, np.pi / 2, rings + 1)[1:]
    # stations: the bottom hemisphere, then the top one; radius r sin(theta)
    zs = np.concatenate([-radius * np.cos(th), L + radius * np.cos(th[::-1])])
    rs = np.concatenate([radius * np.sin(th), radius * np.sin(th[::-1])])
    t = 2 * np.pi * np.arange(sections) / sections
    circle = np.stack([np.cos(t), np.sin(t)], 1)
    st = np.stack([zs, rs, rs, np.zeros_like(rs), np.zeros_like(rs)], 1)
    part = loft(circle, st, slot, axis="z")
    return part.moved(_frame_z_to(d), p0)


def mirror_x(part: Part) -> Part:
    """The mirror image ``x -> -x`` (faces re-wound so they stay outward)."""
    v = part.verts * np.array([-1.0, 1.0, 1.0])
    return Part(v, np.ascontiguousarray(part.faces[:, ::-1]), part.slot)


def pair_x(part: Part) -> list[Part]:
    """The part and its mirror image, for left-right symmetric shapes."""
    return [part, mirror_x(part)]


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# ------------------------------------------------------------------------- assembly
def normalise_parts(parts: list[Part], extent: float = CANONICAL_EXTENT) -> list[Part]:
    """Centre the joint bounding box at the origin and scale its largest side to ``extent``.

    The centre is exactly 0 in x for a symmetric part list (mirror pairs), so the
    symmetry plane stays x = 0.
    """
    allv = np.concatenate([p.verts for p in parts])
    lo, hi = allv.min(0), allv.max(0)
    c = 0.5 * (lo + hi)
    scale = extent / float((hi - lo).max())
    return [Part((p.verts - c) * scale, p.faces, p.slot) for p in parts]


def assemble(parts: list[Part]) -> Shape:
    """Concatenate parts into one mesh, keeping a slot name per face."""
    verts, faces, slots, off = [], [], [], 0
    for p in parts:
        verts.append(p.verts)
        faces.append(p.faces + off)
        slots.append(np.full(len(p.faces), p.slot, dtype=object))
        off += len(p.verts)
    return Shape(
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(slots),
        tuple(parts),
    )
