"""Procedural mesh families: primitives, symmetry, normalisation, topology."""

import numpy as np
import pytest
import torch
import trimesh

from pipeline.data import schema
from pipeline.data.synth import build_shape, groups, instance_rng
from pipeline.data.synth.birds import build_bird
from pipeline.data.synth.parts import (
    assemble,
    cylinder,
    ellipsoid,
    lathe,
    loft,
    rot_x,
    torus,
)
from pipeline.data.synth.shapes import P3D_SUBTYPE_NAMES, build_p3d
from pipeline.metrics.voxel import voxel_centers, voxelize_solid
from tests.conftest import repo_params


def test_evaluation_voxeliser_sees_the_union_of_overlapping_parts():
    """Shapes are concatenated, overlapping parts: their voxels are the union."""
    parts = [
        ellipsoid((0.1, 0.0, 0.0), (0.3, 0.2, 0.25), "a", R=rot_x(0.4)),
        torus((0.0, 0.1, 0.1), 0.25, 0.07, "b", "x"),
        cylinder((-0.3, -0.1, 0.0), (0.3, 0.2, 0.1), 0.1, "c"),
        lathe([0.0, 0.1, 0.2, 0.05, 0.0], [-0.4, -0.4, -0.1, 0.2, 0.3], "d"),
    ]
    pts = voxel_centers(16).reshape(-1, 3).numpy()  # (16^3, 3), [ix, iy, iz] order
    ref = np.zeros(len(pts), dtype=bool)
    for p in parts:
        ref |= trimesh.Trimesh(p.verts, p.faces).contains(pts)
    shape = assemble(parts)
    occ = voxelize_solid(torch.as_tensor(shape.verts), torch.as_tensor(shape.faces), 16)
    assert (occ.numpy() != ref.reshape(16, 16, 16)).sum() == 0


def test_primitives_are_closed_and_outward():
    prof = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1.0]])
    st = [[-0.3, 0.2, 0.1, 0, 0], [0, 0.3, 0.2, 0, 0.05], [0.3, 0.1, 0.1, 0, 0]]
    for p in [loft(prof, st, "a", axis) for axis in "xyz"] + [
        torus((0, 0, 0), 0.3, 0.1, "a", "y"),
        lathe([0.1, 0.2, 0.1], [0, 0.1, 0.2], "a"),
    ]:
        m = trimesh.Trimesh(p.verts, p.faces)
        assert m.is_watertight
        assert m.volume > 0


def test_every_subtype_has_a_name_and_builds():
    assert (
        sum(len(v) for v in P3D_SUBTYPE_NAMES.values())
        == sum(schema.P3D_SUBTYPES.values())
        == 79
    )
    for cat, n in schema.P3D_SUBTYPES.items():
        assert len(P3D_SUBTYPE_NAMES[cat]) == n
    with pytest.raises(ValueError, match="subtype"):
        build_p3d("car", 10, np.random.default_rng(0))
    with pytest.raises(KeyError):
        build_p3d("person", 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape_type"):
        build_bird(14, np.random.default_rng(0))


def test_shapes_are_normalised_symmetric_and_topology_fixed_per_subtype():
    params = repo_params().data.synth
    for family in ("p3d", "cub"):
        for g in groups(family, params):
            shapes = [
                build_shape(
                    g, instance_rng(0, family, g.cat_index, g.subcategory, i, 0)
                )
                for i in range(2)
            ]
            a, b = shapes
            assert np.array_equal(a.faces, b.faces) and list(a.face_slot) == list(
                b.face_slot
            )
            assert not np.allclose(a.verts, b.verts), (
                f"{g.category}/{g.subtype_name}: no variation"
            )
            lo, hi = a.verts.min(0), a.verts.max(0)
            assert abs((hi - lo).max() - 0.9) < 1e-5, g
            assert np.abs(lo + hi).max() < 1e-5, g  # bbox centred
            # the evaluation's voxeliser (winding number: the union of the parts)
            occ = voxelize_solid(torch.as_tensor(a.verts), torch.as_tensor(a.faces))
            occ = occ.numpy()
            assert occ.sum() > 0
            # left-right symmetric: mirror x (axis 0 of the grid) and compare
            assert (occ != occ[::-1]).sum() == 0, f"{g.category}/{g.subtype_name}"


def test_canonical_frame_is_y_down_front_minus_z():
    # a car: wheels (tyres) at the bottom = largest y; the headlights at the front (-z)
    g = next(g for g in groups("p3d", repo_params().data.synth) if g.category == "car")
    sh = build_shape(g, np.random.default_rng(1))
    tyre = sh.verts[np.unique(sh.faces[sh.face_slot == "tyre"])]
    light = sh.verts[np.unique(sh.faces[sh.face_slot == "light"])]
    tail = sh.verts[np.unique(sh.faces[sh.face_slot == "taillight"])]
    assert (
        tyre[:, 1].max() > sh.verts[:, 1].max() - 1e-6
    )  # y down: ground contact has max y
    assert light[:, 2].mean() < 0 < tail[:, 2].mean()
    # a bird: feet at max y, beak toward -z
    bird = build_shape(
        groups("cub", repo_params().data.synth)[0], np.random.default_rng(2)
    )
    beak = bird.verts[np.unique(bird.faces[bird.face_slot == "beak"])]
    legs = bird.verts[np.unique(bird.faces[bird.face_slot == "leg"])]
    assert beak[:, 2].mean() < 0 and legs[:, 1].mean() > 0.2
