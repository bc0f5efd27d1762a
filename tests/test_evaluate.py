"""evaluate() and the figure builders on a tiny synthetic collection and an untrained model."""

import dataclasses

import numpy as np
import pytest
import torch

from pipeline.data.loader import CropDataset
from pipeline.data.masks import import_masks
from pipeline.data.preprocess import preprocess
from pipeline.data.synth import generate
from pipeline.evaluate import evaluate
from pipeline.figures import meanshape_figure, qualitative_figure, weights_figure
from pipeline.model import MCMR
from tests.conftest import repo_params


@pytest.fixture(scope="module")
def test_split(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    sp = dataclasses.replace(
        repo_params().data.synth,
        image_height=64,
        image_width=80,
        p3d_per_subtype=1,
        test_fraction=1.0,
        val_fraction=0.0,
    )
    generate(root / "src", "p3d", sp, progress=False)
    import_masks(
        root / "src",
        "pointrend",
        "png",
        root / "src" / "masks" / "pointrend",
        root / "masks",
    )
    preprocess(root / "src", root / "masks", root / "pre", 64, 0.05, progress=False)
    return root


def test_evaluate_reports_every_metric(test_split):
    classes = ["aeroplane", "car"]
    ds = CropDataset(test_split / "pre", "test", classes)
    assert len(ds) == 18  # one instance per sub-type: 8 + 10
    model = MCMR(num_meanshapes=2, image_size=64, texture_nf=4, deform_hidden=32)
    params = dataclasses.replace(repo_params().eval, qualitative_count=2)
    res = evaluate(model, ds, classes, params)
    m = res.metrics
    for key in (
        "mask_iou_pred_cam",
        "mask_iou_gt_cam",
        "ssim",
        "iou3d_surface",
        "iou3d_solid",
        "cls_acc_majority",
        "cls_acc_hungarian",
    ):
        assert 0.0 <= m[key] <= 1.0, key
    assert m["num_test"] == 18 and m["num_test_with_3d"] == 18
    assert set(m["per_class"]) == set(classes)
    assert m["fid"] is None and "Inception" in m["fid_reason"]
    assert (
        len(m["meanshape_mean_weight"]) == 2
        and abs(sum(m["meanshape_mean_weight"]) - 1) < 1e-5
    )
    assert 0 <= m["pose"]["rotation"] <= 180
    assert res.figures["meanshapes"].shape == (2, 5, 3, 96, 96)
    assert res.figures["q_textured"].shape == (2, 5, 3, 96, 96)


def test_figures_are_pngs(test_split, tmp_path):
    classes = ["aeroplane", "car"]
    ds = CropDataset(test_split / "pre", "test", classes)
    model = MCMR(num_meanshapes=2, image_size=64, texture_nf=4, deform_hidden=32)
    params = dataclasses.replace(repo_params().eval, qualitative_count=2)
    figs = evaluate(model, ds, classes, params).figures
    for fn, name in ((meanshape_figure, "m.png"), (weights_figure, "w.png")):
        fn(figs, tmp_path / name, "test")
    qualitative_figure(figs, tmp_path / "q.png")
    from PIL import Image

    for name in ("m.png", "w.png", "q.png"):
        im = Image.open(tmp_path / name)
        assert im.width > 100 and len(np.unique(np.asarray(im.convert("L")))) > 5, name


def test_evaluate_reports_the_best_mask_fit(test_split):
    classes = ["aeroplane", "car"]
    ds = CropDataset(test_split / "pre", "test", classes)
    model = MCMR(num_meanshapes=2, image_size=64, texture_nf=4, deform_hidden=32)
    params = dataclasses.replace(repo_params().eval, qualitative_count=1)
    m = evaluate(model, ds, classes, params).metrics
    assert (
        0.5 <= m["cls_acc_mask_fit"] <= 1.0
    )  # majority mapping: at least the larger class
    assert 0.0 <= m["selection_is_best_fit"] <= 1.0
    # The fits force each meanshape, so they do not depend on the head: a head saturated
    # on meanshape 0, then on 1, agrees with the best fit on complementary images.
    torch.manual_seed(0)
    with torch.no_grad():
        model.meanshapes.add_(0.05 * torch.randn_like(model.meanshapes))
    picks = []
    for i in range(2):
        with torch.no_grad():
            model.selector.net[-1].weight.zero_()
            model.selector.net[-1].bias.copy_(
                torch.tensor([60.0, 0.0] if i == 0 else [0.0, 60.0])
            )
        picks.append(evaluate(model, ds, classes, params).metrics)
    assert picks[0]["cls_acc_mask_fit"] == picks[1]["cls_acc_mask_fit"]
    assert picks[0]["selection_is_best_fit"] + picks[1][
        "selection_is_best_fit"
    ] == pytest.approx(1.0)
    assert (
        0.0 < picks[0]["selection_is_best_fit"] < 1.0
    )  # the perturbed meanshapes differ in fit


def test_evaluate_counts_predictions_crossing_the_voxel_margin(test_split):
    # DRC's surface voxelisation is blind beyond |v| = 0.484375; the metrics count
    # the predictions that reach there, beside a 3D IoU that is left unclipped.
    classes = ["aeroplane", "car"]
    ds = CropDataset(test_split / "pre", "test", classes)
    model = MCMR(num_meanshapes=2, image_size=64, texture_nf=4, deform_hidden=32)
    params = dataclasses.replace(repo_params().eval, qualitative_count=1)
    with torch.no_grad():
        model.deform.out.weight.zero_()  # predicted shape = the meanshape
        model.deform.out.bias.zero_()
    found = {}
    for radius in (0.3, 0.49):
        with torch.no_grad():
            model.meanshapes.copy_(radius * model.sphere_verts.expand(2, -1, -1))
        found[radius] = evaluate(model, ds, classes, params).metrics
    inside, across = found[0.3], found[0.49]
    assert inside["iou3d_margin_crossings"] == 0
    assert inside["iou3d_margin_fraction"] == 0.0
    assert across["iou3d_margin_crossings"] == 18
    assert across["iou3d_margin_fraction"] == 1.0
    assert "0.484375" in across["iou3d_margin_protocol"]
    per_class = {c: d["iou3d_margin_crossings"] for c, d in across["per_class"].items()}
    assert per_class == {"aeroplane": 8, "car": 10}
