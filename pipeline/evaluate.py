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

import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch
from torch.utils.data import DataLoader

from pipeline.config import EvalParams
from pipeline.geometry import project
from pipeline.metrics import (
    classification_accuracy,
    global_mean_alignment,
    l1,
    mask_iou,
    mesh_iou3d,
    meanshape_usage,
    pose_errors,
    ssim,
)
from pipeline.metrics.fid import FIDUnavailableError, InceptionFeatures, fid
from pipeline.model import MCMR
from pipeline.render import SoftRasterizer, render_turntable

@dataclass
class EvalResult:
    """Metrics (JSON-ready) and arrays for the figures."""

    metrics: dict[str, Any]
    figures: dict[str, np.ndarray]


def load_shapes(collection_dir: Path, shape_ids) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """Ground-truth meshes of a source collection (``shapes/<id>.npz``).

    Args:
        collection_dir: the source collection.
        shape_ids: ids to load (empty strings are skipped).

    Returns:
        id -> (verts (V, 3) float32, faces (F, 3) long).
    """
    out = {}
    for sid in sorted({s for s in shape_ids if isinstance(s, str) and s}):
        path = Path(collection_dir) / "shapes" / f"{sid}.npz"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: ground-truth shape {sid!r} missing")
        with np.load(path) as z:
            out[sid] = (torch.from_numpy(z["verts"]).float(), torch.from_numpy(z["faces"]).long())
    return out


def forced_meanshape_ious(
    model: MCMR, image: torch.Tensor, cam: torch.Tensor, mask: torch.Tensor,
    raster: SoftRasterizer, threshold: float = 0.5,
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
    return torch.stack([
        mask_iou(raster(project(forced[:, i], cam[:, :1], cam[:, 1:3], cam[:, 3:]), model.faces).alpha,
                 mask, threshold)
        for i in range(forced.shape[1])
    ], dim=1)


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def measure_performance(model: MCMR, device: torch.device, repeats: int, image_size: int = 256) -> dict[str, Any]:
    """Parameters, peak memory and batch-1 inference latency (paper's performance table).

    The latency is of the network forward pass (encoder, heads, texture decoder) at
    ``image_size`` px on ``device`` in eval mode, after 3 warm-up runs; an MCMR of the
    same configuration at that input size is built for it (the weights do not change
    the cost). Parameters are reported for that architecture, with and without the
    unused ResNet fc (the official 20.10 M includes it).
    """
    cfg = model.config.to_dict()
    cfg.update(image_size=image_size, imagenet_weights=None)
    net = MCMR(**cfg).to(device).eval()
    params = sum(p.numel() for p in net.parameters())
    fc = sum(p.numel() for n, p in net.named_parameters() if n.startswith("encoder.resnet.fc."))
    x = torch.rand(1, 3, image_size, image_size, device=device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    with torch.inference_mode():
        for i in range(3 + repeats):
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            t0 = time.perf_counter()
            net(x)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if i >= 3:
                times.append((time.perf_counter() - t0) * 1000)
    mem = (torch.cuda.max_memory_allocated(device) / 1024**3) if device.type == "cuda" else _peak_rss_gb()
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU ({torch.get_num_threads()} threads)"
    return {
        "params_m": params / 1e6,
        "params_m_without_unused_fc": (params - fc) / 1e6,
        "params_m_trained_model": sum(p.numel() for p in model.parameters()) / 1e6,
        "peak_memory_gb": mem,
        "latency_ms_mean": float(np.mean(times)),
        "latency_ms_std": float(np.std(times)),
        "device": name,
        "protocol": (
            f"batch 1, {image_size} px, network forward only, mean +- std of {repeats} runs after 3 warm-up; "
            + ("peak CUDA memory allocated" if device.type == "cuda" else "peak process RSS (whole evaluation)")
        ),
    }


def evaluate(
    model: MCMR,
    test_ds,
    collection_dir: Path,
    classes: list[str],
    params: EvalParams,
    device: str | torch.device = "cpu",
    batch_size: int = 16,
    measure_perf: bool = True,
    progress: Optional[Callable] = None,
) -> EvalResult:
    """Evaluate a trained model on the test split.

    Args:
        model: the trained :class:`MCMR`.
        test_ds: ``CropDataset`` of the test split (no augmentation).
        collection_dir: the source collection (ground-truth shapes).
        classes: category names in the order of ``test_ds.classes``.
        params: ``params.eval``.
        device: where to run.
        batch_size: evaluation batch.
        measure_perf: add the performance numbers.
        progress: optional iterator wrapper (tqdm).

    Returns:
        :class:`EvalResult`.
    """
    device = torch.device(device)
    model = model.to(device).eval()
    size = test_ds.image_size
    raster = SoftRasterizer.for_image_size(size)
    faces, sphere = model.faces, model.sphere_verts
    manifest = test_ds.manifest
    shapes = load_shapes(collection_dir, manifest["shape_id"].iloc[test_ds.rows].tolist())
    loader = DataLoader(test_ds, batch_size=batch_size, shuffle=False)
    keep = {k: [] for k in ("iou_pred", "iou_gt", "fit", "ssim", "l1", "cat", "weights", "verts", "rows",
                            "s", "t", "q", "s_gt", "t_gt", "q_gt")}
    real, fake = [], []
    qual = []
    with torch.no_grad():
        it = progress(loader) if progress else loader
        for batch in it:
            image = batch["image"].to(device)
            mask = batch["mask"].to(device)
            cam = batch["cam"].to(device)
            out = model(image)
            s, t, q = out.cam.s, out.cam.t, out.cam.q
            pred = raster(project(out.verts, s, t, q), faces, None, out.texture, sphere)
            gtc = raster(project(out.verts, cam[:, :1], cam[:, 1:3], cam[:, 3:]), faces, None, out.texture, sphere)
            keep["iou_pred"].append(mask_iou(pred.alpha, mask, params.mask_threshold))
            keep["iou_gt"].append(mask_iou(gtc.alpha, mask, params.mask_threshold))
            keep["fit"].append(forced_meanshape_ious(model, image, cam, mask, raster, params.mask_threshold).cpu())
            target = image * mask
            keep["ssim"].append(ssim(pred.rgb.clamp(0, 1), target))
            keep["l1"].append(l1(pred.rgb.clamp(0, 1), target))
            keep["cat"].append(batch["category"])
            keep["weights"].append(out.weights.cpu())
            keep["verts"].append(out.verts.cpu())
            keep["rows"].append(batch["index"])
            for k, v in (("s", s), ("t", t), ("q", q), ("s_gt", cam[:, :1]), ("t_gt", cam[:, 1:3]), ("q_gt", cam[:, 3:])):
                keep[k].append(v.cpu())
            if params.inception_weights:
                real.append(target.cpu())
                fake.append(pred.rgb.clamp(0, 1).cpu())
            if sum(x["image"].shape[0] for x in qual) < params.qualitative_count:
                qual.append({"image": image.cpu(), "mask": mask.cpu(), "out": out, "rgb_pred": pred.rgb.cpu()})
    cat = torch.cat(keep["cat"])
    weights = torch.cat(keep["weights"])
    verts = torch.cat(keep["verts"])
    rows = torch.cat(keep["rows"]).numpy()
    ious_pred, ious_gt = torch.cat(keep["iou_pred"]).cpu(), torch.cat(keep["iou_gt"]).cpu()
    ssims, l1s = torch.cat(keep["ssim"]).cpu(), torch.cat(keep["l1"]).cpu()

    m: dict[str, Any] = {
        "num_test": int(len(cat)),
        "mask_iou_pred_cam": float(ious_pred.mean()),
        "mask_iou_gt_cam": float(ious_gt.mean()),
        "mask_threshold": params.mask_threshold,
        "ssim": float(ssims.mean()),
        "l1": float(l1s.mean()),
        "level": int(model.level),
        "num_verts": int(model.meanshapes.shape[1]),
    }
    # 3D IoU against the instance's ground-truth mesh.
    shape_ids = manifest["shape_id"].to_numpy()[rows]
    has = np.array([isinstance(x, str) and x in shapes for x in shape_ids])
    iou_s = iou_v = None
    if has.any():
        idx = np.flatnonzero(has)
        gt = [shapes[shape_ids[i]] for i in idx]
        pv = verts[idx]
        align = None
        if params.global_alignment:
            align = global_mean_alignment(list(pv), [g[0] for g in gt])
        iou_s = mesh_iou3d(pv, faces.cpu(), gt, method="surface_fill", resolution=params.voxel_resolution, alignment=align)
        iou_v = mesh_iou3d(pv, faces.cpu(), gt, method="solid", resolution=params.voxel_resolution, alignment=align)
        m["num_test_with_3d"] = int(has.sum())
        m["global_alignment"] = params.global_alignment
    else:
        m["iou3d_reason"] = "no 3D ground truth in this dataset"
    # Per class, then the class mean (as the paper's per-class tables).
    per_class: dict[str, dict[str, float]] = {}
    for k, name in enumerate(classes):
        sel = (cat == k).numpy()
        if not sel.any():
            continue
        d = {
            "count": int(sel.sum()),
            "mask_iou_pred_cam": float(ious_pred[sel].mean()),
            "mask_iou_gt_cam": float(ious_gt[sel].mean()),
            "ssim": float(ssims[sel].mean()),
            "l1": float(l1s[sel].mean()),
        }
        if iou_s is not None:
            pos = np.flatnonzero(has & sel)
            where = np.searchsorted(np.flatnonzero(has), pos)
            if len(pos):
                d["iou3d_surface"] = float(iou_s[where].mean())
                d["iou3d_solid"] = float(iou_v[where].mean())
        per_class[name] = d
    m["per_class"] = per_class
    if iou_s is not None:
        m["iou3d_surface"] = float(np.mean([d["iou3d_surface"] for d in per_class.values() if "iou3d_surface" in d]))
        m["iou3d_solid"] = float(np.mean([d["iou3d_solid"] for d in per_class.values() if "iou3d_solid" in d]))
        m["iou3d_protocol"] = (
            f"{params.voxel_resolution}^3 grid over [-0.5, 0.5]^3; mean over instances per class, then over classes"
        )
    # Shape selection as a classifier.
    S = weights.shape[1]
    argmax = weights.argmax(1)
    cls = classification_accuracy(argmax, cat, S, len(classes))
    m["cls_acc_majority"] = cls.majority_accuracy
    m["cls_acc_hungarian"] = cls.hungarian_accuracy
    m["cls_confusion"] = cls.confusion.tolist()
    # The same with each image's best-fitting meanshape (mask IoU under the GT camera,
    # every meanshape forced in turn) instead of the head's argmax: what the mask
    # objective alone can tell apart, and how often the head picks that meanshape.
    best_fit = torch.cat(keep["fit"]).argmax(1)
    m["cls_acc_mask_fit"] = classification_accuracy(best_fit, cat, S, len(classes)).majority_accuracy
    m["selection_is_best_fit"] = float((best_fit == argmax).float().mean())
    if "bicycle" in classes and "motorbike" in classes:
        merged = cat.clone()
        merged[cat == classes.index("motorbike")] = classes.index("bicycle")
        m["cls_acc_merged"] = classification_accuracy(argmax, merged, S, len(classes)).majority_accuracy
    usage = meanshape_usage(weights)
    m["meanshape_mean_weight"] = usage.mean_weight.tolist()
    m["meanshape_argmax_fraction"] = usage.argmax_fraction.tolist()
    # Pose.
    pe = pose_errors(*(torch.cat(keep[k]) for k in ("s", "t", "q", "s_gt", "t_gt", "q_gt")))
    m["pose"] = {k: float(getattr(pe, k).float().mean()) for k in ("azimuth", "elevation", "roll", "rotation", "scale", "translation")}
    # FID, dataset level.
    if params.inception_weights:
        try:
            net = InceptionFeatures(params.inception_weights).to(device)
            m["fid"] = fid(torch.cat(real), torch.cat(fake), net)
            m["fid_protocol"] = "dataset level: all GT-masked test crops vs all renders, torchvision InceptionV3 pool features"
        except FIDUnavailableError as e:
            m["fid"], m["fid_reason"] = None, str(e)
    else:
        m["fid"], m["fid_reason"] = None, "no InceptionV3 weights (eval.inception_weights)"
    if measure_perf:
        m["perf"] = measure_performance(model, device, params.latency_repeats)
    figures = _figure_arrays(model, qual, params.qualitative_count, weights, cat)
    return EvalResult(m, figures)


@torch.no_grad()
def _figure_arrays(model: MCMR, qual: list[dict], count: int, weights, cat) -> dict[str, np.ndarray]:
    faces, sphere = model.faces, model.sphere_verts
    size = 96
    # Learned meanshapes at 5 rotations.
    ms = render_turntable(model.meanshapes.detach(), faces, size)
    figs = {"meanshapes": ms.cpu().numpy(), "weights": weights.numpy(), "category": cat.numpy()}
    if qual:
        image = torch.cat([q["image"] for q in qual])[:count]
        outs = [q["out"] for q in qual]
        meanshape = torch.cat([o.meanshape for o in outs])[:count]
        verts = torch.cat([o.verts for o in outs])[:count]
        tex = torch.cat([o.texture for o in outs])[:count]
        rgb_pred = torch.cat([q["rgb_pred"] for q in qual])[:count]
        figs["q_input"] = image.numpy()
        figs["q_render"] = rgb_pred.clamp(0, 1).numpy()
        figs["q_meanshape"] = render_turntable(meanshape, faces, size, views=1)[:, 0].cpu().numpy()
        figs["q_shape"] = render_turntable(verts, faces, size, views=1)[:, 0].cpu().numpy()
        figs["q_textured"] = render_turntable(verts, faces, size, texture=tex, sphere_verts=sphere).cpu().numpy()
    return figs
