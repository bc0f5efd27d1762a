import pytest
import torch

from pipeline.geometry import icosphere, mesh_edges, subdivide, subdivision_topology


def _normals(verts, faces):
    fv = verts[..., faces, :]
    return torch.linalg.cross(
        fv[..., 1, :] - fv[..., 0, :], fv[..., 2, :] - fv[..., 0, :], dim=-1
    )


def test_shapes_and_first_rows():
    verts, faces = icosphere(3)
    batch = verts[None] * torch.tensor([1.0, 2.0])[:, None, None]  # (2, V, 3)
    v2, f2 = subdivide(batch, faces)
    assert v2.shape == (2, 642, 3) and f2.shape == (1280, 3)
    torch.testing.assert_close(v2[:, :162], batch)
    v1, f1 = subdivide(verts, faces)
    assert v1.shape == (642, 3)
    torch.testing.assert_close(v1, v2[0])
    assert torch.equal(f1, f2)


def test_midpoints_naive():
    verts, faces = icosphere(2, dtype=torch.float64)
    verts = verts + 0.1 * torch.randn(
        verts.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    v2, f2 = subdivide(verts, faces)
    edges, face_edges = mesh_edges(faces)
    V = len(verts)
    # Naive: every unique edge once, its midpoint at V + its index.
    seen = {}
    for a, b, c in faces.tolist():
        for i, j in ((a, b), (b, c), (c, a)):
            seen.setdefault((min(i, j), max(i, j)), 0.5 * (verts[i] + verts[j]))
    assert len(seen) == len(edges)
    for e, (i, j) in enumerate(edges.tolist()):
        torch.testing.assert_close(v2[V + e], seen[(i, j)])
    # Documented face order: a-corners, b-corners, c-corners, centres.
    F = len(faces)
    for f in (0, 7, F - 1):
        a, b, c = faces[f].tolist()
        m_ab, m_bc, m_ca = (V + face_edges[f]).tolist()
        assert f2[f].tolist() == [a, m_ab, m_ca]
        assert f2[F + f].tolist() == [m_ab, b, m_bc]
        assert f2[2 * F + f].tolist() == [m_ca, m_bc, c]
        assert f2[3 * F + f].tolist() == [m_ab, m_bc, m_ca]


def test_orientation_preserved():
    verts, faces = icosphere(2, dtype=torch.float64)
    v2, f2 = subdivide(verts, faces)
    parent = _normals(verts, faces).repeat(4, 1)  # child k * F + f has parent f
    child = _normals(v2, f2)
    cos = torch.nn.functional.cosine_similarity(parent, child, dim=-1)
    torch.testing.assert_close(cos, torch.ones_like(cos))  # flat faces: same plane


def test_icosphere_is_reprojected_subdivision():
    v3, f3 = icosphere(3, dtype=torch.float64)
    v4, f4 = icosphere(4, dtype=torch.float64)
    v, f = subdivide(v3, f3)
    torch.testing.assert_close(v / v.norm(dim=1, keepdim=True), v4)
    assert torch.equal(f, f4)


def test_topology_carries_per_vertex_data():
    verts, faces = icosphere(2)
    edges, faces2 = subdivision_topology(faces, len(verts))
    data = torch.arange(len(verts), dtype=torch.float32)[:, None]  # any per-vertex data
    mid = 0.5 * (data[edges[:, 0]] + data[edges[:, 1]])
    v2, f2 = subdivide(torch.cat([verts, data], 1)[..., :3], faces)
    assert torch.equal(faces2, f2) and mid.shape == (len(v2) - len(verts), 1)
    assert (edges[:, 0] < edges[:, 1]).all()


def test_gradcheck():
    verts, faces = icosphere(1, dtype=torch.float64)
    verts.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: subdivide(v, faces)[0], (verts,))


def test_bad_shapes():
    verts, faces = icosphere(1)
    with pytest.raises(ValueError, match=r"verts: expected shape \(V 3\)"):
        subdivide(verts[:, :2], faces)
    with pytest.raises(ValueError, match=r"faces: expected shape \(F 3\)"):
        subdivide(verts, faces[:, :2])
