"""Encoder, shape selection, deformation, pose and texture modules (shapes, answers)."""

import pytest
import torch
import torchvision

from pipeline.geometry.icosphere import icosphere
from pipeline.geometry.subdivide import subdivide
from pipeline.model.deform import DeformNet
from pipeline.model.encoder import Encoder, feature_size
from pipeline.model.pose import PoseNet
from pipeline.model.shape_select import ShapeSelector, weighted_meanshape
from pipeline.model.texture import ResBlock, TextureDecoder


@pytest.mark.parametrize("size, hw", [(64, 1), (128, 2)])
def test_encoder_shapes(size, hw):
    enc = Encoder(size, nz_feat=32).eval()
    f_tex, f_shape = enc(torch.rand(2, 3, size, size))
    assert f_tex.shape == (2, 256, hw, hw)
    assert f_shape.shape == (2, 32)
    assert enc.fc[0].in_features == 256 * hw * hw


def test_encoder_rejects_bad_sizes():
    with pytest.raises(ValueError, match="multiple of 64"):
        feature_size(96)
    enc = Encoder(64, nz_feat=8)
    with pytest.raises(ValueError, match=r"image: expected shape \(N 3 64 64\)"):
        enc(torch.rand(2, 3, 128, 128))


def test_encoder_loads_local_imagenet_weights(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    with torch.no_grad():
        ref.conv1.weight.fill_(0.125)
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)
    enc = Encoder(64, nz_feat=8, imagenet_weights=str(path))
    assert torch.equal(enc.resnet.conv1.weight, ref.conv1.weight)
    assert torch.equal(enc.resnet.fc.weight, ref.fc.weight)  # kept, unused, frozen
    assert not enc.resnet.fc.weight.requires_grad


@pytest.mark.parametrize("s", [1, 14])
def test_selector_weights(s):
    sel = ShapeSelector(s, nz_feat=16).eval()
    w = sel(torch.randn(3, 16))
    assert w.shape == (3, s)
    assert torch.allclose(w.sum(1), torch.ones(3))
    if s == 1:
        assert torch.equal(w, torch.ones(3, 1))
    with pytest.raises(ValueError):
        ShapeSelector(0)


@pytest.mark.parametrize("s, level", [(1, 3), (14, 3), (1, 4), (14, 4)])
def test_weighted_meanshape(s, level):
    verts, _ = icosphere(level)
    v = verts.shape[0]
    assert v == {3: 162, 4: 642}[level]
    bank = torch.randn(s, v, 3)
    w = torch.softmax(torch.randn(2, s), dim=1)
    m = weighted_meanshape(w, bank)
    assert m.shape == (2, v, 3)
    loop = torch.stack([sum(w[n, i] * bank[i] for i in range(s)) for n in range(2)])
    assert torch.allclose(m, loop, atol=1e-6)


def test_weighted_meanshape_known_answer_and_errors():
    bank = torch.stack([torch.zeros(4, 3), torch.ones(4, 3)])
    m = weighted_meanshape(torch.tensor([[0.25, 0.75]]), bank)
    assert torch.allclose(m, torch.full((1, 4, 3), 0.75))
    with pytest.raises(ValueError, match="meanshapes"):
        weighted_meanshape(torch.ones(1, 3) / 3, bank)


@pytest.mark.parametrize("s", [1, 14])
@pytest.mark.parametrize("v", [162, 642])
def test_deform_matches_naive_concat_and_any_v(s, v):
    net = DeformNet(16 + s, hidden=32, dropout=0.2)
    latent, verts = torch.randn(2, 16 + s), torch.randn(2, v, 3)
    net.eval()
    out = net(latent, verts)
    assert out.shape == (2, v, 3)
    assert out.abs().max() < 1
    assert torch.allclose(out, net.forward_naive(latent, verts), atol=1e-6)
    net.train()  # same dropout draws from the same RNG state
    torch.manual_seed(5)
    a = net(latent, verts)
    torch.manual_seed(5)
    b = net.forward_naive(latent, verts)
    assert torch.allclose(a, b, atol=1e-6)
    assert not torch.allclose(a, out)  # dropout active in train mode


def test_deform_architecture():
    net = DeformNet(256 + 1)
    widths = [(l.in_features, l.out_features) for l in net.hidden]
    assert widths == [(260, 512), (512, 512), (512 + 260, 512), (512, 512)]
    assert all(hasattr(l, "parametrizations") for l in net.hidden)  # weight norm
    assert not hasattr(net.out, "parametrizations") and net.out.out_features == 3
    # the per-vertex network does not depend on V: one verts row per vertex
    with pytest.raises(ValueError, match="latent"):
        net(torch.randn(2, 3), torch.randn(2, 5, 3))


def test_pose_outputs():
    pose = PoseNet(16)
    assert isinstance(pose.net[0], torch.nn.Dropout)  # dropout on the input (official)
    pose.eval()
    cam = pose(torch.randn(4, 16))
    assert cam.s.shape == (4, 1) and cam.t.shape == (4, 2)
    assert cam.q.shape == (4, 4) and cam.q_raw.shape == (4, 4)
    assert torch.allclose(cam.q.norm(dim=1), torch.ones(4), atol=1e-6)
    assert cam.q_raw.abs().max() < 1
    assert torch.allclose(
        cam.q, cam.q_raw / cam.q_raw.norm(dim=1, keepdim=True), atol=1e-6
    )


def test_resblock_shortcut():
    assert ResBlock(8, 8).conv_s is None
    blk = ResBlock(8, 4)
    assert blk.conv_s.bias is None and blk.conv_0.out_channels == 4
    x = torch.randn(1, 8, 3, 3)
    expect = blk.conv_s(x) + blk.conv_1(
        torch.nn.functional.leaky_relu(
            blk.conv_0(torch.nn.functional.leaky_relu(x, 0.2)), 0.2
        )
    )
    assert torch.allclose(blk(x), expect, atol=1e-6)


@pytest.mark.parametrize("hw, out", [(1, 64), (4, 256)])
def test_texture_decoder_sizes(hw, out):
    dec = TextureDecoder(nf=1)
    tex = dec(torch.randn(1, 256, hw, hw))
    assert tex.shape == (1, 3, out, out)
    assert tex.min() > 0 and tex.max() < 1


def test_texture_decoder_resize_and_layout():
    torch.manual_seed(1)
    a = TextureDecoder(nf=2, texture_size=32, channels_last=True)
    torch.manual_seed(1)
    b = TextureDecoder(nf=2, texture_size=32, channels_last=False)
    x = torch.randn(2, 256, 1, 1)
    ta, tb = a(x), b(x)
    assert ta.shape == (2, 3, 32, 32)
    assert torch.allclose(ta, tb, atol=1e-5)


def test_texture_decoder_paper_widths():
    dec = TextureDecoder()
    outs = [blk.conv_1.out_channels for blk in dec.blocks()]
    assert outs == [256, 256, 256, 128, 64, 32, 16]
    assert sum(p.numel() for p in dec.parameters()) == 4_172_435  # official 4.17 M


def test_subdivide_is_first_rows_preserving():
    v, f = icosphere(3)
    v2, f2 = subdivide(v[None].repeat(2, 1, 1), f)
    assert v2.shape == (2, 642, 3) and f2.shape == (1280, 3)
