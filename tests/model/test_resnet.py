"""The encoder's ResNet-18 against torchvision's ``resnet18``: names, init, outputs."""

import subprocess
import sys

import torch
import torchvision

from pipeline.model.resnet import ResNet18


def test_same_names_shapes_and_weights_from_the_same_seed():
    torch.manual_seed(3)
    ref = torchvision.models.resnet18(weights=None)
    after_ref = torch.get_rng_state()
    torch.manual_seed(3)
    ours = ResNet18()
    assert torch.equal(torch.get_rng_state(), after_ref)  # the stream goes on the same
    a, b = ref.state_dict(), ours.state_dict()
    assert list(a) == list(b)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert [n for n, _ in ref.named_modules()] == [n for n, _ in ours.named_modules()]


def test_same_outputs_and_gradients_and_loads_a_torchvision_state_dict(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)
    ours = ResNet18()
    ours.load_state_dict(torch.load(path, weights_only=True))
    x = torch.randn(2, 3, 64, 64)
    for net in (ref, ours):
        net.zero_grad()
        net(x).square().sum().backward()
    assert torch.equal(ours(x), ref(x))
    for (n, p), q in zip(ref.named_parameters(), ours.parameters()):
        assert torch.equal(p.grad, q.grad), n


def test_training_and_evaluation_do_not_import_torchvision():
    code = (
        "import sys, stages.train, stages.evaluate; print('torchvision' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"
