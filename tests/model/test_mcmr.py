"""The full MCMR network: outputs, subdivision, gradients, parameter count."""

import pytest
import torch

from pipeline.geometry.quaternion import quaternion_from_euler
from pipeline.losses import MCMRCriterion
from pipeline.model import MCMR, MCMRConfig
from pipeline.model.mcmr import MEANSHAPE_RADIUS

TINY = {"texture_nf": 2, "deform_hidden": 32, "nz_feat": 32}
WEIGHTS = {
    "mask": 100.0,
    "smooth_shape": 6.0,
    "smooth_deform": 1.8,
    "deform": 0.05,
    "pose": 20.0,
    "pose_reg": 2.0,
    "color": 0.03,
    "style": 0.05,
    "percept": 0.8,
}


def test_parameter_count_matches_paper(capsys):
    model = MCMR(num_meanshapes=1, image_size=256)
    fc = sum(p.numel() for p in model.encoder.resnet.fc.parameters())
    n3 = sum(p.numel() for p in model.parameters())
    model.subdivide_()
    n4 = sum(p.numel() for p in model.parameters())
    with capsys.disabled():
        print(
            f"\nMCMR S=1 @256 px parameters: level 3 {n3:,} with the unused resnet fc "
            f"({n3 - fc:,} without); level 4 {n4:,} ({n4 - fc:,} without)"
        )
    assert abs(n3 - 20.10e6) / 20.10e6 < 0.02
    assert n4 == 20_103_116  # the official count (its meanshapes are 642 x 3)
    assert fc == 513_000


@pytest.mark.parametrize("s", [1, 14])
def test_forward_outputs_levels_3_and_4(s):
    model = MCMR(num_meanshapes=s, image_size=64, **TINY).eval()
    x = torch.rand(2, 3, 64, 64)
    for v in (162, 642):
        out = model(x)
        assert out.weights.shape == (2, s)
        for t in (out.meanshape, out.delta, out.verts):
            assert t.shape == (2, v, 3)
        assert torch.allclose(out.verts, out.meanshape + out.delta)
        assert out.cam.s.shape == (2, 1) and out.cam.t.shape == (2, 2)
        assert out.cam.q.shape == (2, 4) and out.cam.q_raw.shape == (2, 4)
        assert out.texture.shape == (2, 3, 64, 64)
        if v == 162:
            faces = model.subdivide_()
            assert faces.shape == (1280, 3) and torch.equal(faces, model.faces)


def test_meanshape_init_and_subdivision_in_place():
    model = MCMR(num_meanshapes=3, image_size=64, **TINY)
    m = model.meanshapes.detach().clone()
    assert m.shape == (3, 162, 3)
    assert torch.allclose(
        m.norm(dim=-1), torch.full((3, 162), MEANSHAPE_RADIUS), atol=1e-6
    )
    old = model.meanshapes
    model.subdivide_()
    assert model.level == 4 and model.meanshapes is not old
    assert isinstance(model.meanshapes, torch.nn.Parameter)
    assert model.meanshapes.shape == (3, 642, 3) and model.sphere_verts.shape == (
        642,
        3,
    )
    assert torch.equal(model.meanshapes[:, :162], m)
    assert model.faces.max() == 641
    assert set(model.state_dict()) >= {"meanshapes", "faces", "sphere_verts"}
    assert "pixel_mean" not in model.state_dict()


def test_input_shape_is_checked():
    model = MCMR(num_meanshapes=1, image_size=64, **TINY)
    with pytest.raises(ValueError, match="image"):
        model(torch.rand(2, 3, 32, 32))


def test_config_roundtrip():
    cfg = MCMRConfig(num_meanshapes=4, image_size=128)
    assert MCMRConfig(**cfg.to_dict()) == cfg
    model = MCMR(cfg, texture_nf=4)
    assert model.config.texture_nf == 4 and model.config.num_meanshapes == 4


def test_gradients_reach_every_parameter_group():
    torch.manual_seed(0)
    model = MCMR(num_meanshapes=2, image_size=64, **TINY).train()
    crit = MCMRCriterion(64, WEIGHTS)
    n = 3
    image = torch.rand(n, 3, 64, 64)
    mask = torch.zeros(n, 1, 64, 64)
    mask[..., 16:48, 12:52] = 1
    q = quaternion_from_euler(
        torch.tensor([0.3, 1.0, 2.0]), torch.full((n,), 0.2), torch.zeros(n)
    )
    cam = torch.cat([torch.full((n, 1), 1.5), torch.zeros(n, 2), q], dim=1)
    out = crit(
        model(image),
        model.faces,
        model.sphere_verts,
        image,
        mask,
        cam,
        torch.tensor([True, False, True]),
    )
    out.total.backward()
    groups = {
        "encoder": [
            p
            for n_, p in model.encoder.named_parameters()
            if not n_.startswith("resnet.fc")
        ],
        "selector": list(model.selector.parameters()),
        "meanshapes": [model.meanshapes],
        "deform": list(model.deform.parameters()),
        "pose": list(model.pose.parameters()),
        "texture": list(model.texture.parameters()),
    }
    for name, params in groups.items():
        assert params
        for p in params:
            assert p.grad is not None, name
            assert torch.isfinite(p.grad).all(), name
        assert sum(float(p.grad.abs().sum()) for p in params) > 0, name
    assert model.encoder.resnet.fc.weight.grad is None  # unused, as official


def test_forced_meanshape_shapes_match_a_one_hot_selection():
    torch.manual_seed(0)
    model = MCMR(num_meanshapes=3, image_size=64, texture_nf=4, deform_hidden=32).eval()
    with torch.no_grad():
        # Make the meanshapes differ.
        model.meanshapes.add_(0.05 * torch.randn_like(model.meanshapes))
    image = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        forced = model.forced_meanshape_shapes(image)
        assert forced.shape == (2, 3, 162, 3)
        last = model.selector.net[-1]
        for i in range(3):
            last.weight.zero_()
            last.bias.copy_(torch.zeros(3).index_fill_(0, torch.tensor(i), 60.0))
            out = model(image)
            assert out.weights[:, i].min() >= 1 - 1e-6
            torch.testing.assert_close(forced[:, i], out.verts, atol=1e-6, rtol=0)
        # Really different shapes.
        assert (forced[:, 0] - forced[:, 1]).abs().max() > 1e-3
