import pytest
import torch

from pipeline.geometry import icosphere, mesh_edges


@pytest.mark.parametrize(
    "level, nv, nf", [(1, 12, 20), (2, 42, 80), (3, 162, 320), (4, 642, 1280)]
)
def test_counts(level, nv, nf):
    verts, faces = icosphere(level)
    assert verts.shape == (nv, 3) and faces.shape == (nf, 3)
    assert faces.dtype == torch.long and verts.dtype == torch.float32
    assert nv == 10 * 4 ** (level - 1) + 2


@pytest.mark.parametrize("level", [1, 3])
def test_unit_closed_outward(level):
    verts, faces = icosphere(level, dtype=torch.float64)
    torch.testing.assert_close(
        verts.norm(dim=1), torch.ones(len(verts), dtype=torch.float64)
    )
    fv = verts[faces]  # (F, 3, 3)
    normal = torch.linalg.cross(fv[:, 1] - fv[:, 0], fv[:, 2] - fv[:, 0], dim=-1)
    assert ((normal * fv.mean(1)).sum(-1) > 0).all()  # counter-clockwise from outside
    edges, _ = mesh_edges(faces)
    assert len(verts) - len(edges) + len(faces) == 2  # Euler characteristic of a sphere
    # Closed 2-manifold: every directed edge appears once, its reverse once.
    directed = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    keys = directed[:, 0] * len(verts) + directed[:, 1]
    rev = directed[:, 1] * len(verts) + directed[:, 0]
    assert keys.unique().numel() == keys.numel()
    assert torch.isin(rev, keys).all()


def test_level1_is_icosahedron():
    verts, _ = icosphere(1, dtype=torch.float64)
    d = torch.cdist(verts, verts)
    d = d + torch.eye(12, dtype=torch.float64) * 10
    nearest = d.min(dim=1).values
    torch.testing.assert_close(nearest, nearest[:1].expand(12))  # all edges equal
    assert ((d - nearest[0]).abs() < 1e-9).sum(1).eq(5).all()  # 5 neighbours each


def test_device_dtype():
    verts, faces = icosphere(2, device="cpu", dtype=torch.float64)
    assert verts.dtype == torch.float64 and faces.device.type == "cpu"


@pytest.mark.parametrize("level", [0, -1, 1.5])
def test_bad_level(level):
    with pytest.raises(ValueError, match="level must be an integer >= 1"):
        icosphere(level)
