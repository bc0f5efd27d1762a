"""The fast paths of the model and losses against their literal references.

Guards: the factored / fused deformation network computing another function than
the per-vertex MLP on ``[f_shape, w, v]`` (outputs or gradients), its dropout draws
or gradient sums drifting from the autograd form (which would move training by
more than nothing), the parameter layout changing (old checkpoints would not load),
and the in-place texture decoder, the channels-last max pool and the shared LAB
conversion changing a single bit or clobbering a caller's tensor.
"""

import pytest
import torch
import torch.nn.functional as F

import pipeline.losses as losses
from pipeline.geometry.quaternion import quaternion_from_euler
from pipeline.losses import MCMRCriterion, color_loss, color_style_losses, style_loss
from pipeline.model import MCMR
from pipeline.model.deform import DeformNet
from pipeline.model.encoder import max_pool
from pipeline.model.texture import ResBlock, TextureDecoder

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


def _grads(fn, inputs, params, upstream, seed=5):
    torch.manual_seed(seed)  # the same dropout draws for every form
    out = fn(*inputs)
    return out, torch.autograd.grad(out, [*inputs, *params], upstream)


@pytest.mark.parametrize("train", [True, False])
@pytest.mark.parametrize("s, v", [(1, 162), (14, 642)])
def test_deform_factored_matches_unfactored_float64(s, v, train):
    torch.manual_seed(0)
    net = DeformNet(16 + s, hidden=48, dropout=0.2).double().train(train)
    latent = torch.randn(3, 16 + s, dtype=torch.float64, requires_grad=True)
    verts = (0.3 * torch.randn(3, v, 3, dtype=torch.float64)).requires_grad_()
    up = torch.randn(3, v, 3, dtype=torch.float64)
    params = list(net.parameters())
    ref, g_ref = _grads(net.forward_naive, (latent, verts), params, up)
    for form in (net.forward, net.forward_autograd):  # fused (CPU) and autograd
        out, g = _grads(form, (latent, verts), params, up)
        torch.testing.assert_close(out, ref, atol=1e-10, rtol=0)
        for a, b in zip(g, g_ref):
            torch.testing.assert_close(a, b, atol=1e-10, rtol=0)
    if train:  # dropout really on, and the same draws in every form
        net.eval()
        assert (net.forward_naive(latent, verts) - ref).abs().max() > 1e-3


def test_deform_fused_is_the_autograd_form_bit_for_bit():
    torch.manual_seed(0)
    net = DeformNet(256 + 14).train()  # paper widths, level 4
    latent = torch.randn(4, 270, requires_grad=True)
    verts = (0.3 * torch.randn(4, 642, 3)).requires_grad_()
    up = torch.randn(4, 642, 3)
    params = list(net.parameters())
    a, ga = _grads(net.forward, (latent, verts), params, up)
    b, gb = _grads(net.forward_autograd, (latent, verts), params, up)
    assert torch.equal(a, b)
    assert all(torch.equal(x, y) for x, y in zip(ga, gb))


def test_deform_parameters_keep_their_names_and_count():
    net = DeformNet(256 + 1)
    names = {
        f"hidden.{i}.{k}"
        for i in range(4)
        for k in (
            "bias",
            "parametrizations.weight.original0",
            "parametrizations.weight.original1",
        )
    } | {"out.weight", "out.bias"}
    assert set(net.state_dict()) == names
    model = MCMR(num_meanshapes=1, image_size=256)
    assert sum(p.numel() for p in model.parameters()) == 20_101_676


def _texture_reference(dec: TextureDecoder, f_tex: torch.Tensor) -> torch.Tensor:
    """The decoder written out of place: the reference for the in-place activations."""
    x = f_tex.contiguous(memory_format=torch.channels_last)
    blocks = dec.blocks()
    for i, b in enumerate(blocks):
        x_s = x if b.conv_s is None else b.conv_s(x)
        dx = b.conv_0(F.leaky_relu(x, 0.2))
        x = x_s + b.conv_1(F.leaky_relu(dx, 0.2))
        if i < len(blocks) - 1:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
    return torch.sigmoid(dec.conv_img(F.leaky_relu(x, 0.2)))


def test_texture_decoder_in_place_is_bit_for_bit():
    torch.manual_seed(0)
    dec = TextureDecoder(nf=2)
    f_tex = torch.randn(2, 256, 1, 1, requires_grad=True)
    up = torch.randn(2, 3, 64, 64)
    params = list(dec.parameters())
    a, ga = _grads(dec, (f_tex,), params, up)
    b, gb = _grads(lambda x: _texture_reference(dec, x), (f_tex,), params, up)
    assert torch.equal(a, b)
    assert all(torch.equal(x, y) for x, y in zip(ga, gb))
    x = torch.randn(1, 256, 2, 2)
    with torch.no_grad():
        ref = _texture_reference(dec, x)
        assert torch.equal(dec(x), ref)
    with torch.inference_mode():
        assert torch.equal(dec(x), ref)


@pytest.mark.parametrize("grad", [False, True])
def test_resblock_leaves_its_input_alone_unless_told(grad):
    blk = ResBlock(8, 4)
    x = torch.randn(2, 8, 3, 3, requires_grad=grad)
    keep = x.detach().clone()
    with torch.set_grad_enabled(grad):
        out = blk(x)
        assert torch.equal(x.detach(), keep)
        again = blk(x, overwrite_input=True)  # taken in place only without a graph
    assert torch.equal(out.detach(), again.detach())
    assert torch.equal(x.detach(), keep) == grad


@pytest.mark.parametrize("shape", [(1, 64, 128, 128), (3, 8, 9, 7)])
def test_max_pool_channels_last_is_bit_for_bit(shape):
    pool = torch.nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
    x = torch.randn(*shape)
    with torch.no_grad():
        out = max_pool(pool, x)
    assert torch.equal(out, pool(x)) and out.is_contiguous()
    xg = x.clone().requires_grad_()
    out = max_pool(pool, xg)  # with a graph: the plain call, its backward
    assert out.grad_fn is not None and torch.equal(out.detach(), pool(x))


def test_color_style_losses_are_the_two_terms_bit_for_bit():
    torch.manual_seed(0)
    rgb = torch.rand(2, 3, 16, 16, requires_grad=True)
    image = torch.rand(2, 3, 16, 16)
    mask = (torch.rand(2, 1, 16, 16) > 0.4).float()
    color, style = color_style_losses(rgb, image, mask)
    (ga,) = torch.autograd.grad(0.03 * color + 0.05 * style, rgb)
    c2, s2 = color_loss(rgb, image, mask), style_loss(rgb, image, mask)
    (gb,) = torch.autograd.grad(0.03 * c2 + 0.05 * s2, rgb)
    assert torch.equal(color, c2) and torch.equal(style, s2) and torch.equal(ga, gb)
    with pytest.raises(ValueError, match="mask"):
        color_style_losses(rgb, image, mask[:, :, :8])


def _step_grads(model, crit):
    n = 3
    g = torch.Generator().manual_seed(1)
    image = torch.rand(n, 3, 64, 64, generator=g)
    mask = torch.zeros(n, 1, 64, 64)
    mask[..., 16:48, 12:52] = 1
    q = quaternion_from_euler(
        torch.tensor([0.3, 1.0, 2.0]), torch.full((n,), 0.2), torch.zeros(n)
    )
    cam = torch.cat([torch.full((n, 1), 1.5), torch.zeros(n, 2), q], dim=1)
    model.zero_grad(set_to_none=True)
    torch.manual_seed(7)  # dropout draws
    out = crit(
        model(image), model.faces, model.sphere_verts, image, mask, cam,
        torch.tensor([True, False, True]),
    )  # fmt: skip
    out.total.backward()
    return out.total.detach(), {k: p.grad for k, p in model.named_parameters()}


def test_training_step_is_the_reference_step_bit_for_bit(monkeypatch):
    """A whole loss + backward with every fast path vs every reference form.

    The meanshapes get gradients from the render and from both of the deformation
    network's xyz inputs; the fused node must hand them to autograd so that they are
    summed in the reference order.
    """
    torch.manual_seed(0)
    model = MCMR(
        num_meanshapes=3, image_size=64, texture_nf=2, deform_hidden=48, nz_feat=32
    ).train()
    model.subdivide_()
    crit = MCMRCriterion(64, WEIGHTS)
    total, grads = _step_grads(model, crit)
    monkeypatch.setattr(DeformNet, "forward", DeformNet.forward_autograd)
    monkeypatch.setattr(TextureDecoder, "forward", _texture_reference)
    monkeypatch.setattr(
        losses,
        "color_style_losses",
        lambda r, i, m: (color_loss(r, i, m), style_loss(r, i, m)),
    )
    total_ref, grads_ref = _step_grads(model, crit)
    assert torch.equal(total, total_ref)
    for k, g in grads_ref.items():
        assert (g is None) == (grads[k] is None), k
        assert g is None or torch.equal(grads[k], g), k
