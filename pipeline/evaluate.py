"""Evaluation of one trained setting: every metric of the paper's tables.

Protocols (README, "Deviations"): mask IoU binarises the soft silhouette at
``eval.mask_threshold`` (0.5; the official ``> 0`` dilates by about a pixel);
SSIM / L1 compare the GT-masked input with the render from the predicted camera;
FID is one dataset-level distance over the whole test split (the official per-image
FID cannot run); 3D IoU compares the predicted canonical mesh with the instance's
ground-truth mesh on a 32^3 grid over [-0.5, 0.5]^3, both by the DRC surface +
hole-fill voxelisation and by solid occupancy (winding number).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader

from pipeline.config import EvalParams
from pipeline.data.errors import read_json
from pipeline.data.shapes import load_shapes
from pipeline.geometry import project
from pipeline.metrics import (
    classification_accuracy,
    global_mean_alignment,
    l1,
    margin_crossings,
    mask_iou,
    meanshape_usage,
    mesh_iou3d,
    pose_errors,
    ssim,
    visible_half_width,
)
from pipeline.metrics.fid import FIDUnavailableError, InceptionFeatures, fid
from pipeline.model import MCMR
from pipeline.render import SoftRasterizer, render_turntable


@dataclass
class EvalResult:
    """Metrics (JSON-ready) and arrays for the figures."""

    metrics: dict[str, Any]
    figures: dict[str, np.ndarray]


def forced_meanshape_ious(
    model: MCMR,
    image: torch.Tensor,
    cam: torch.Tensor,
    mask: torch.Tensor,
    raster: SoftRasterizer,
    threshold: float = 0.5,
) -> torch.Tensor:
    """Mask IoU of each forced meanshape's shape (:meth:`MCMR.forced_meanshape_shapes`)
    rendered with the ground-truth camera.

    Args:
        model: the network.
        image: (N, 3, H, W) float in [0, 1].
        cam: (N, 7) float ground-truth camera (s, tx, ty, qw, qx, qy, qz).
        mask: (N, 1, H, W) float ground-truth mask.
        raster: the silhouette renderer at H x W.
        threshold: binarisation threshold of :func:`mask_iou`.

    Returns:
        (N, S) float; its argmax over S is each image's best-fitting meanshape.
    """
    forced = model.forced_meanshape_shapes(image)  # (N, S, V, 3)
    s, t, q = cam[:, :1], cam[:, 1:3], cam[:, 3:]
    ious = []
    for i in range(forced.shape[1]):
        alpha = raster(project(forced[:, i], s, t, q), model.faces).alpha
        ious.append(mask_iou(alpha, mask, threshold))
    return torch.stack(ious, dim=1)


class _Collected(NamedTuple):
    """What evaluation keeps of the M test images, in loader order (on the CPU).

    Attributes:
        cat: (M,) long, class index in ``classes``.
        rows: (M,) int numpy, the manifest row of each image.
        weights: (M, S) float, shape-selection weights.
        verts: (M, V, 3) float, predicted canonical shapes.
        iou_pred: (M,) float, mask IoU of the render from the predicted camera.
        iou_gt: (M,) float, mask IoU of the render from the ground-truth camera.
        ssim: (M,) float, SSIM of the render against the GT-masked input.
        l1: (M,) float, L1 of it.
        fit: (M, S) float, :func:`forced_meanshape_ious`.
        cams: s (M, 1), t (M, 2), q (M, 4) predicted, then the same ground truth.
        real: GT-masked input batches (n, 3, H, W), for FID (empty without it).
        fake: render batches (n, 3, H, W), for FID (empty without it).
        qual: the first batches (inputs, outputs, renders) for the figures.
    """

    cat: torch.Tensor
    rows: np.ndarray
    weights: torch.Tensor
    verts: torch.Tensor
    iou_pred: torch.Tensor
    iou_gt: torch.Tensor
    ssim: torch.Tensor
    l1: torch.Tensor
    fit: torch.Tensor
    cams: tuple[torch.Tensor, ...]
    real: list[torch.Tensor]
    fake: list[torch.Tensor]
    qual: list[dict]


_CAMS = ("s", "t", "q", "s_gt", "t_gt", "q_gt")


def _batch_results(model: MCMR, raster: SoftRasterizer, image, mask, cam, threshold):
    """Forward pass, renders and per-image values of one test batch.

    Args:
        model: the network (eval mode).
        raster: the renderer at the crop size.
        image: (n, 3, H, W) float in [0, 1].
        mask: (n, 1, H, W) float ground-truth mask.
        cam: (n, 7) float ground-truth camera.
        threshold: mask binarisation threshold.

    Returns:
        The :class:`MCMROutput`, the render from the predicted camera, the
        GT-masked input and name -> per-image values (n, ...) on the CPU.
    """
    faces, sphere = model.faces, model.sphere_verts
    out = model(image)
    s, t, q = out.cam.s, out.cam.t, out.cam.q
    gt = (cam[:, :1], cam[:, 1:3], cam[:, 3:])
    pred = raster(project(out.verts, s, t, q), faces, None, out.texture, sphere)
    gtc = raster(project(out.verts, *gt), faces, None, out.texture, sphere)
    target = image * mask
    values = {
        "iou_pred": mask_iou(pred.alpha, mask, threshold),
        "iou_gt": mask_iou(gtc.alpha, mask, threshold),
        "fit": forced_meanshape_ious(model, image, cam, mask, raster, threshold),
        "ssim": ssim(pred.rgb.clamp(0, 1), target),
        "l1": l1(pred.rgb.clamp(0, 1), target),
        "weights": out.weights,
        "verts": out.verts,
        **dict(zip(_CAMS, (s, t, q, *gt))),
    }
    return out, pred, target, {k: v.cpu() for k, v in values.items()}


@torch.no_grad()
def _collect(model, loader, raster, params: EvalParams, device) -> _Collected:
    """Run the model over the test split; keep what the metrics and figures need."""
    keep: dict[str, list] = {"cat": [], "rows": []}
    real, fake, qual = [], [], []
    for batch in loader:
        image = batch["image"].to(device)
        mask = batch["mask"].to(device)
        cam = batch["cam"].to(device)
        out, pred, target, values = _batch_results(
            model, raster, image, mask, cam, params.mask_threshold
        )
        for k, v in values.items():
            keep.setdefault(k, []).append(v)
        keep["cat"].append(batch["category"])
        keep["rows"].append(batch["index"])
        if params.inception_weights:
            real.append(target.cpu())
            fake.append(pred.rgb.clamp(0, 1).cpu())
        if sum(x["image"].shape[0] for x in qual) < params.qualitative_count:
            rgb_pred = pred.rgb.cpu()
            qual.append(
                {
                    "image": image.cpu(),
                    "mask": mask.cpu(),
                    "out": out,
                    "rgb_pred": rgb_pred,
                }
            )
    cat = {k: torch.cat(v) for k, v in keep.items()}
    return _Collected(
        cat["cat"],
        cat["rows"].numpy(),
        cat["weights"],
        cat["verts"],
        cat["iou_pred"],
        cat["iou_gt"],
        cat["ssim"],
        cat["l1"],
        cat["fit"],
        tuple(cat[k] for k in _CAMS),
        real,
        fake,
        qual,
    )


def _image_metrics(col: _Collected, params: EvalParams, model: MCMR) -> dict[str, Any]:
    """Test count, mask IoU, SSIM, L1 (means over images) and the mesh size."""
    return {
        "num_test": len(col.cat),
        "mask_iou_pred_cam": float(col.iou_pred.mean()),
        "mask_iou_gt_cam": float(col.iou_gt.mean()),
        "mask_threshold": params.mask_threshold,
        "ssim": float(col.ssim.mean()),
        "l1": float(col.l1.mean()),
        "level": int(model.level),
        "num_verts": int(model.meanshapes.shape[1]),
    }


class _Iou3d(NamedTuple):
    """3D IoU of the K test images that have a ground-truth shape.

    Attributes:
        has: (M,) bool numpy, which images have one.
        surface: (K,) float, by the surface + hole-fill voxelisation.
        solid: (K,) float, by solid occupancy.
        margin: (K,) bool, the prediction reaches the grid's blind outer half cell
            (:func:`~pipeline.metrics.margin_crossings`).
    """

    has: np.ndarray
    surface: torch.Tensor
    solid: torch.Tensor
    margin: torch.Tensor


def _iou3d(verts, faces, shape_ids, shapes, params: EvalParams) -> _Iou3d | None:
    """3D IoU against each instance's ground-truth mesh; None if no image has one.

    Args:
        verts: (M, V, 3) float, predicted canonical shapes.
        faces: (F, 3) long.
        shape_ids: (M,) the ground-truth shape id of each image (or not a string).
        shapes: id -> (verts, faces), from :func:`pipeline.data.shapes.load_shapes`.
        params: ``params.eval`` (grid resolution, global alignment).
    """
    has = np.array([isinstance(x, str) and x in shapes for x in shape_ids])
    if not has.any():
        return None
    idx = np.flatnonzero(has)
    gt = [shapes[shape_ids[i]] for i in idx]
    pv = verts[idx]
    align = None
    if params.global_alignment:
        align = global_mean_alignment(list(pv), [g[0] for g in gt])
    kw = {"resolution": params.voxel_resolution, "alignment": align}
    surface = mesh_iou3d(pv, faces, gt, method="surface_fill", **kw)
    solid = mesh_iou3d(pv, faces, gt, method="solid", **kw)
    margin = margin_crossings(pv, params.voxel_resolution, alignment=align)
    return _Iou3d(has, surface, solid, margin)


def _iou3d_coverage(iou3d: _Iou3d | None, params: EvalParams) -> dict[str, Any]:
    if iou3d is None:
        return {"iou3d_reason": "no 3D ground truth in this dataset"}
    return {
        "num_test_with_3d": int(iou3d.has.sum()),
        "global_alignment": params.global_alignment,
        **_margin_metrics(iou3d.margin, params.voxel_resolution),
    }


def _margin_metrics(margin: torch.Tensor, resolution: int) -> dict[str, Any]:
    h = visible_half_width(resolution)
    return {
        "iou3d_margin_crossings": int(margin.sum()),
        "iou3d_margin_fraction": float(margin.float().mean()),
        "iou3d_margin_protocol": (
            f"predictions (with 3D ground truth) with a vertex beyond |v| = {h:g} "
            "after the alignment: the DRC voxelisation drops that part of the "
            "surface and the hole filling may leak; the 3D IoU is not clipped"
        ),
    }


def _per_class(
    col: _Collected, classes: list[str], iou3d: _Iou3d | None
) -> dict[str, dict[str, float]]:
    """Per-class means, as the paper's per-class tables (absent classes left out)."""
    per_class: dict[str, dict[str, float]] = {}
    for k, name in enumerate(classes):
        sel = (col.cat == k).numpy()
        if not sel.any():
            continue
        d = {
            "count": int(sel.sum()),
            "mask_iou_pred_cam": float(col.iou_pred[sel].mean()),
            "mask_iou_gt_cam": float(col.iou_gt[sel].mean()),
            "ssim": float(col.ssim[sel].mean()),
            "l1": float(col.l1[sel].mean()),
        }
        if iou3d is not None:
            pos = np.flatnonzero(iou3d.has & sel)
            where = np.searchsorted(np.flatnonzero(iou3d.has), pos)
            if len(pos):
                d["iou3d_surface"] = float(iou3d.surface[where].mean())
                d["iou3d_solid"] = float(iou3d.solid[where].mean())
                d["num_with_3d"] = len(pos)
                d["iou3d_margin_crossings"] = int(iou3d.margin[where].sum())
        per_class[name] = d
    return per_class


def _iou3d_class_means(per_class: dict, resolution: int) -> dict[str, Any]:
    """3D IoU: the mean over instances per class, then over classes."""
    m = {}
    for key in ("iou3d_surface", "iou3d_solid"):
        m[key] = float(np.mean([d[key] for d in per_class.values() if key in d]))
    m["iou3d_protocol"] = (
        f"{resolution}^3 grid over [-0.5, 0.5]^3; mean over instances per class, "
        "then over classes"
    )
    return m


def _merged_two_wheelers(cat: torch.Tensor, classes: list[str]) -> torch.Tensor | None:
    """Class indices with motorbike counted as bicycle (the paper's 4-class merge).

    None unless both classes are evaluated.
    """
    if not ("bicycle" in classes and "motorbike" in classes):
        return None
    merged = cat.clone()
    merged[cat == classes.index("motorbike")] = classes.index("bicycle")
    return merged


def _selection_metrics(col: _Collected, classes: list[str]) -> dict[str, Any]:
    """Shape selection as a classifier, against the classes and the best mask fit."""
    S, K = col.weights.shape[1], len(classes)
    argmax = col.weights.argmax(1)
    cls = classification_accuracy(argmax, col.cat, S, K)
    m = {
        "cls_acc_majority": cls.majority_accuracy,
        "cls_acc_hungarian": cls.hungarian_accuracy,
        "cls_confusion": cls.confusion.tolist(),
    }
    # The same with each image's best-fitting meanshape (mask IoU under the GT
    # camera, every meanshape forced in turn) instead of the head's argmax: what the
    # mask objective alone can tell apart, and how often the head picks that one.
    best_fit = col.fit.argmax(1)
    fit = classification_accuracy(best_fit, col.cat, S, K)
    m["cls_acc_mask_fit"] = fit.majority_accuracy
    m["selection_is_best_fit"] = float((best_fit == argmax).float().mean())
    merged = _merged_two_wheelers(col.cat, classes)
    if merged is not None:
        merged_cls = classification_accuracy(argmax, merged, S, K)
        m["cls_acc_merged"] = merged_cls.majority_accuracy
        merged_fit = classification_accuracy(best_fit, merged, S, K)
        m["cls_acc_mask_fit_merged"] = merged_fit.majority_accuracy
    usage = meanshape_usage(col.weights)
    m["meanshape_mean_weight"] = usage.mean_weight.tolist()
    m["meanshape_argmax_fraction"] = usage.argmax_fraction.tolist()
    return m


def _pose_metrics(col: _Collected) -> dict[str, float]:
    """Mean pose errors of the predicted cameras against the ground truth."""
    pe = pose_errors(*col.cams)
    keys = ("azimuth", "elevation", "roll", "rotation", "scale", "translation")
    return {k: float(getattr(pe, k).float().mean()) for k in keys}


def _fid_metrics(col: _Collected, params: EvalParams, device) -> dict[str, Any]:
    """Dataset-level FID, or None with the reason it could not run."""
    if not params.inception_weights:
        return {
            "fid": None,
            "fid_reason": "no InceptionV3 weights (eval.inception_weights)",
        }
    try:
        net = InceptionFeatures(params.inception_weights).to(device)
        return {
            "fid": fid(torch.cat(col.real), torch.cat(col.fake), net),
            "fid_protocol": (
                "dataset level: all GT-masked test crops vs all renders, "
                "torchvision InceptionV3 pool features"
            ),
        }
    except FIDUnavailableError as e:
        return {"fid": None, "fid_reason": str(e)}


def evaluate(
    model: MCMR,
    test_ds,
    classes: list[str],
    params: EvalParams,
    device: str | torch.device = "cpu",
    batch_size: int = 16,
    progress: Callable | None = None,
) -> EvalResult:
    """Evaluate a trained model on the test split.

    Args:
        model: the trained :class:`MCMR`.
        test_ds: ``CropDataset`` of the test split (no augmentation); its folder's
            ``shapes.npz`` and ``meta.json`` give the ground-truth meshes and the
            collection's source (synthetic or real).
        classes: category names in the order of ``test_ds.classes``.
        params: ``params.eval``.
        device: where to run.
        batch_size: evaluation batch.
        progress: optional iterator wrapper (tqdm).

    Returns:
        :class:`EvalResult`.
    """
    device = torch.device(device)
    model = model.to(device).eval()
    raster = SoftRasterizer.for_image_size(test_ds.image_size)
    shape_ids = test_ds.manifest["shape_id"]
    shapes = load_shapes(test_ds.dir, shape_ids.iloc[test_ds.rows].tolist())
    loader = DataLoader(test_ds, batch_size=batch_size, shuffle=False)
    col = _collect(
        model, progress(loader) if progress else loader, raster, params, device
    )

    m = _image_metrics(col, params, model)
    meta = read_json(test_ds.dir / "meta.json")
    m["data_source"] = meta["collection_source"]  # "synthetic" | "real", per setting
    faces = model.faces.cpu()
    iou3d = _iou3d(col.verts, faces, shape_ids.to_numpy()[col.rows], shapes, params)
    m.update(_iou3d_coverage(iou3d, params))
    m["per_class"] = _per_class(col, classes, iou3d)
    if iou3d is not None:
        m.update(_iou3d_class_means(m["per_class"], params.voxel_resolution))
    m.update(_selection_metrics(col, classes))
    m["pose"] = _pose_metrics(col)
    m.update(_fid_metrics(col, params, device))
    figures = _figure_arrays(
        model, col.qual, params.qualitative_count, col.weights, col.cat
    )
    return EvalResult(m, figures)


@torch.no_grad()
def _figure_arrays(
    model: MCMR, qual: list[dict], count: int, weights, cat
) -> dict[str, np.ndarray]:
    faces, sphere = model.faces, model.sphere_verts
    size = 96
    # Learned meanshapes at 5 rotations.
    ms = render_turntable(model.meanshapes.detach(), faces, size)
    figs = {
        "meanshapes": ms.cpu().numpy(),
        "weights": weights.numpy(),
        "category": cat.numpy(),
    }
    if qual:
        image = torch.cat([q["image"] for q in qual])[:count]
        outs = [q["out"] for q in qual]
        meanshape = torch.cat([o.meanshape for o in outs])[:count]
        verts = torch.cat([o.verts for o in outs])[:count]
        tex = torch.cat([o.texture for o in outs])[:count]
        rgb_pred = torch.cat([q["rgb_pred"] for q in qual])[:count]
        figs["q_input"] = image.numpy()
        figs["q_render"] = rgb_pred.clamp(0, 1).numpy()
        figs["q_meanshape"] = (
            render_turntable(meanshape, faces, size, views=1)[:, 0].cpu().numpy()
        )
        figs["q_shape"] = (
            render_turntable(verts, faces, size, views=1)[:, 0].cpu().numpy()
        )
        figs["q_textured"] = (
            render_turntable(verts, faces, size, texture=tex, sphere_verts=sphere)
            .cpu()
            .numpy()
        )
    return figs
