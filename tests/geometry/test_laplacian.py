import math

import pytest
import torch

from pipeline.geometry import (
    cot_laplacian,
    icosphere,
    laplacian_smoothing_loss,
    uniform_laplacian,
)


def uniform_laplacian_naive(verts, faces):
    """(L V)_i = mean of the neighbours of i minus v_i, by Python loops."""
    nbrs = [set() for _ in range(verts.shape[-2])]
    for a, b, c in faces.tolist():
        for i, j in ((a, b), (b, c), (c, a)):
            nbrs[i].add(j)
            nbrs[j].add(i)
    out = torch.zeros_like(verts)
    for i, ns in enumerate(nbrs):
        if ns:
            out[..., i, :] = verts[..., sorted(ns), :].mean(-2) - verts[..., i, :]
        else:
            out[..., i, :] = -verts[..., i, :]
    return out


def cot_laplacian_naive(verts, faces):
    """Weighted mean with w_ij = cot(alpha) + cot(beta) by loops, angles by acos."""
    V = verts.shape[0]
    w = {}
    for f in faces.tolist():
        for k in range(3):
            i, j, o = (
                f[(k + 1) % 3],
                f[(k + 2) % 3],
                f[k],
            )  # angle at o is opposite (i, j)
            u, v = verts[i] - verts[o], verts[j] - verts[o]
            ang = torch.acos((u @ v) / (u.norm() * v.norm()))
            cot = 1.0 / math.tan(float(ang))
            for a, b in ((i, j), (j, i)):
                w[(a, b)] = w.get((a, b), 0.0) + cot
    out = torch.zeros_like(verts)
    for i in range(V):
        items = [(j, wij) for (a, j), wij in w.items() if a == i]
        tot = sum(x for _, x in items)
        out[i] = sum(x * verts[j] for j, x in items) / tot - verts[i]
    return out


def _mesh(level=2, n=2, seed=0):
    verts, faces = icosphere(level, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    return verts + 0.05 * torch.randn(
        (n,) + verts.shape, generator=g, dtype=torch.float64
    ), faces


def test_uniform_vs_naive():
    verts, faces = _mesh()
    torch.testing.assert_close(
        uniform_laplacian(verts, faces), uniform_laplacian_naive(verts, faces)
    )
    torch.testing.assert_close(
        uniform_laplacian(verts[0], faces), uniform_laplacian_naive(verts[0], faces)
    )


def test_uniform_isolated_vertex():
    verts = torch.randn(1, 5, 3, dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])  # vertex 4 unused
    out = uniform_laplacian(verts, faces)
    torch.testing.assert_close(out, uniform_laplacian_naive(verts, faces))
    torch.testing.assert_close(out[0, 4], -verts[0, 4])


def test_cot_vs_naive():
    verts, faces = _mesh(level=1, n=1)
    torch.testing.assert_close(
        cot_laplacian(verts, faces)[0], cot_laplacian_naive(verts[0], faces)
    )


def test_flat_grid_interior_is_zero():
    # A regular grid of right triangles: interior vertices are the mean of their
    # neighbours for both Laplacians.
    n = 4
    xy = torch.stack(
        torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij"), -1
    )
    verts = torch.cat(
        [xy.reshape(-1, 2).double(), torch.zeros(n * n, 1, dtype=torch.float64)], 1
    )
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            faces += [[a, b, d], [a, d, c]]
    faces = torch.tensor(faces)
    interior = [5, 6, 9, 10]
    torch.testing.assert_close(
        uniform_laplacian(verts, faces)[interior],
        torch.zeros(4, 3, dtype=torch.float64),
    )
    torch.testing.assert_close(
        cot_laplacian(verts, faces)[interior], torch.zeros(4, 3, dtype=torch.float64)
    )


def test_loss_definition_and_scaling():
    verts, faces = _mesh()
    loss = laplacian_smoothing_loss(verts, faces)
    ref = (
        uniform_laplacian_naive(verts, faces).norm(dim=-1).mean(-1).mean()
    )  # mean of meshes
    torch.testing.assert_close(loss, ref)
    torch.testing.assert_close(
        laplacian_smoothing_loss(2 * verts, faces), 2 * loss
    )  # unsquared
    assert laplacian_smoothing_loss(verts, faces, method="cot").shape == ()


def test_loss_gradcheck():
    verts, faces = _mesh(level=1, n=2)
    verts.requires_grad_(True)
    for method in ("uniform", "cot"):
        assert torch.autograd.gradcheck(
            lambda v, m=method: laplacian_smoothing_loss(v, faces, m), (verts,)
        )


def test_pytorch3d_agreement():
    p3d = pytest.importorskip("pytorch3d.loss")
    from pytorch3d.structures import Meshes

    verts, faces = _mesh()
    ref = p3d.mesh_laplacian_smoothing(
        Meshes(list(verts.float()), [faces] * 2), method="uniform"
    )
    torch.testing.assert_close(laplacian_smoothing_loss(verts.float(), faces), ref)


def test_bad_inputs():
    verts, faces = _mesh()
    with pytest.raises(ValueError, match="unknown method"):
        laplacian_smoothing_loss(verts, faces, method="cotcurv")
    with pytest.raises(ValueError, match=r"verts: expected shape \(N V 3\)"):
        uniform_laplacian(verts[..., :2], faces)
