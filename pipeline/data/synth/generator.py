"""The embedded default dataset: procedural Pascal-like and CUB-like source collections.

``generate_p3d(out_dir, params)`` writes the 12 Pascal3D+ categories (79 procedural
sub-types, :mod:`pipeline.data.synth.shapes`) and ``generate_cub(out_dir, params)`` the
bird family (14 ``has_shape`` types, :mod:`pipeline.data.synth.birds`), each as a **source collection**
(``pipeline/data/schema.py``): ``manifest.parquet``, ``images/<id>.png``,
``shapes/<id>.npz``, ``masks/pointrend/<id>.png`` (the exact render alpha: the
PointRend analogue), for birds also ``masks/gt/<id>.png`` (the same exact masks),
``masks/maskrcnn/instances.json`` (coarse Mask R-CNN-like masks, COCO RLE, with
distractor detections) and ``meta.json``.

Scenes. One object per image, rendered with ``pipeline.render.rasterize_exact``
over a random textured background. Camera: azimuth uniform over 360 deg,
elevation uniform in [-10, 40] deg (85 %) or [-25, 65] deg (15 %), roll
N(0, 3 deg) clipped to +-8 deg, ``q = quaternion_from_euler(az, el, roll)``; the
scale makes the projected bbox fill 40-80 % of the image (larger relative side),
and the translation puts it off-centre, fully inside the image (85 %) or cut by
the border (15 %). ``truncated`` = the mask touches the image border;
``occluded`` and ``difficult`` are always False.

Camera units. The manifest camera is in SOURCE PIXELS (schema):
``u = s (R v)_x + tx``, ``v = s (R v)_y + ty`` with continuous pixel coordinates.
To render an H x W image in normalised coordinates (``x = 2u/W - 1``,
``y = 2v/H - 1``, ``pixel_to_ndc`` per axis) we project with ``s = 1, t = 0`` and
scale the axes separately: ``x = (2 s / W) (R v)_x + (2 tx / W - 1)``,
``y = (2 s / H) (R v)_y + (2 ty / H - 1)`` (:func:`pipeline.geometry.camera.pixel_camera_to_ndc`). Depth is
``(R v)_z``, unscaled.

Masks. ``fine`` = the exact alpha (tight bbox: x0, y0 = min col, row; x1, y1 =
max + 1). ``coarse`` = Mask R-CNN-like: the fine mask in a slightly jittered box
is area-averaged to ``coarse_mask_resolution``^2, bilinearly pasted back,
its boundary displaced by a smooth random field of ~``coarse_boundary_noise`` px,
thresholded at 0.5. ``instances.json`` lists per image the true detection (score
0.75-0.995) plus, for some images, distractors: a low-score (0.05-0.45) blob of
the same category away from the object, a fragment of the object with a lower
score, or another category (sometimes with a HIGHER score than the true one). The
intended instance-choice rule: among detections of the object's category, take
the one whose mask box overlaps the annotated bbox most (IoU), ties by score
("highest score within the category" picks the same one); "highest score of any
category" and "first listed" are wrong by design.

Determinism. Every instance draws from its own ``numpy`` generator seeded by
(seed, family, category, sub-type, index), so the bytes do not depend on batching
or counts (instance k of a sub-type is the same whatever ``p3d_per_subtype``, only
its split may change); torch runs on one thread while generating (restored after);
PNGs use a fixed compression level, npz members a fixed zip timestamp, ids are
sorted and ``meta.json`` has no timestamps. Output is written atomically
(:func:`pipeline.atomic.atomic_dir`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from tqdm import tqdm

from pipeline.atomic import atomic_dir, write_npz
from pipeline.config import SynthParams
from pipeline.data import schema
from pipeline.data.boxes import mask_bbox
from pipeline.data.manifest import manifest_frame, write_manifest
from pipeline.data.rle import encode_rle
from pipeline.data.synth.birds import bird_colours, build_bird
from pipeline.data.synth.parts import Shape, assemble
from pipeline.data.synth.shapes import P3D_SUBTYPE_NAMES, build_p3d
from pipeline.data.synth.texture import (
    Appearance,
    background,
    lambert,
    sample_appearance,
    solid_pattern,
)
from pipeline.geometry import quaternion_from_euler, quaternion_to_matrix
from pipeline.geometry.camera import project_pixel_camera
from pipeline.render import rasterize_exact

FAMILIES = ("p3d", "cub")
PNG_COMPRESS_LEVEL = 1
RENDER_BATCH = 12
_DISTRACTOR_CATEGORIES = ("person", "dog", "cat", "potted plant") + schema.P3D_CLASSES


@dataclass(frozen=True)
class Group:
    """Instances of one sub-type (shared topology, rendered in batches)."""

    family: str
    category: str
    cat_index: int
    subcategory: int
    subtype_name: str
    count: int


@dataclass(frozen=True)
class SceneCamera:
    """A source-image camera in pixel units (schema ``cam_*``)."""

    s: float
    tx: float
    ty: float
    q: tuple[float, float, float, float]


# ------------------------------------------------------------------------- utilities
def instance_rng(
    seed: int,
    family: str,
    cat_index: int,
    subcategory: int,
    index: int,
    stream: int = 0,
) -> np.random.Generator:
    """The generator of one instance and random stream (shape 0, look 1, camera 2, ...)."""
    fam = FAMILIES.index(family)
    return np.random.default_rng([seed, fam, cat_index, subcategory, index, stream])


def groups(family: str, params: SynthParams) -> list[Group]:
    """The sub-type groups of a family with their instance counts, in id order."""
    if family == "p3d":
        return [
            Group("p3d", c, ci, k, P3D_SUBTYPE_NAMES[c][k], params.p3d_per_subtype)
            for ci, c in enumerate(schema.P3D_CLASSES)
            for k in range(schema.P3D_SUBTYPES[c])
        ]
    if family == "cub":
        return [
            Group("cub", "bird", 0, k, name, params.cub_per_shape_type)
            for k, name in enumerate(schema.CUB_SHAPE_TYPES)
        ]
    raise ValueError(f"family: expected one of {FAMILIES}, got {family!r}")


def instance_id(g: Group, index: int) -> str:
    """``<category>_<subtype:02d>_<index:04d>`` (sorts in generation order)."""
    return f"{g.category}_{g.subcategory:02d}_{index:04d}"


def split_assignment(
    n: int, params: SynthParams, rng: np.random.Generator
) -> list[str]:
    """Splits of the ``n`` instances of a group: ``round(n * fraction)`` test and val."""
    n_test = math.floor(n * params.test_fraction + 0.5)
    n_val = math.floor(n * params.val_fraction + 0.5)
    n_test = min(n_test, n)
    n_val = min(n_val, n - n_test)
    labels = ["test"] * n_test + ["val"] * n_val + ["train"] * (n - n_test - n_val)
    order = rng.permutation(n)
    out = [""] * n
    for rank, i in enumerate(order):
        out[i] = labels[rank]
    return out


def build_shape(g: Group, rng: np.random.Generator) -> Shape:
    """The canonical mesh of one instance (verts rounded to float32, as stored)."""
    parts = (
        build_p3d(g.category, g.subcategory, rng)
        if g.family == "p3d"
        else build_bird(g.subcategory, rng)
    )
    shape = assemble(parts)
    v32 = shape.verts.astype(np.float32).astype(np.float64)
    return Shape(v32, shape.faces, shape.face_slot, shape.parts)


def sample_camera(
    verts: np.ndarray,
    height: int,
    width: int,
    rng: np.random.Generator,
) -> tuple[SceneCamera, bool]:
    """Draw a viewpoint, scale and translation as described in the module docstring.

    Args:
        verts: (V, 3) float canonical vertices.
        height: H.
        width: W.
        rng: the instance's camera generator.

    Returns:
        The pixel-unit camera and whether it was drawn as a truncated view.
    """
    az = rng.uniform(0, 2 * math.pi)
    if rng.random() < 0.85:
        el = math.radians(rng.uniform(-10, 40))
    else:
        el = math.radians(rng.uniform(-25, 65))
    roll = math.radians(float(np.clip(rng.normal(0, 3), -8, 8)))
    q = quaternion_from_euler(
        *(torch.tensor(a, dtype=torch.float64) for a in (az, el, roll))
    )
    R = quaternion_to_matrix(q).numpy()
    xy = (verts @ R.T)[:, :2]
    lo, hi = xy.min(0), xy.max(0)
    ext = np.maximum(hi - lo, 1e-6)
    fill = rng.uniform(0.4, 0.8)
    s = fill * min(width / ext[0], height / ext[1])
    bw, bh = s * ext
    truncated = bool(rng.random() < 0.15)
    if truncated:
        mx, my = (width - bw) / 2 + 0.25 * bw, (height - bh) / 2 + 0.25 * bh
    else:
        mx, my = max(0.0, (width - bw) / 2) * 0.9, max(0.0, (height - bh) / 2) * 0.9
    cx = width / 2 + rng.uniform(-1, 1) * mx
    cy = height / 2 + rng.uniform(-1, 1) * my
    # bbox centre in the camera frame is s * (lo + hi) / 2 + t
    tx, ty = cx - s * 0.5 * (lo[0] + hi[0]), cy - s * 0.5 * (lo[1] + hi[1])
    qv = tuple(float(v) for v in q.tolist())
    return SceneCamera(float(s), float(tx), float(ty), qv), truncated


# ------------------------------------------------------------------------- rendering
@dataclass
class Rendered:
    """A batch of rendered scenes.

    Attributes:
        image: (N, 3, H, W) float in [0, 1].
        alpha: (N, 1, H, W) float in {0, 1}, the exact silhouette.
    """

    image: torch.Tensor
    alpha: torch.Tensor


def render_scenes(
    shapes: list[Shape],
    looks: list[Appearance],
    cams: list[SceneCamera],
    backgrounds: torch.Tensor,
    height: int,
    width: int,
) -> Rendered:
    """Render instances that share one topology over their backgrounds.

    Args:
        shapes: N shapes with identical ``faces``.
        looks: N appearances (same slot order).
        cams: N pixel-unit cameras.
        backgrounds: (N, 3, H, W) float.
        height: H.
        width: W.

    Returns:
        The composited images and exact alphas.
    """
    faces_np = shapes[0].faces
    for sh in shapes[1:]:
        if sh.faces.shape != faces_np.shape or not np.array_equal(sh.faces, faces_np):
            raise ValueError("render_scenes: all shapes of a batch must share faces")
    dt = torch.float64
    verts = torch.as_tensor(
        np.stack([sh.verts for sh in shapes]), dtype=dt
    )  # (N, V, 3)
    faces = torch.as_tensor(faces_np, dtype=torch.long)
    s = torch.tensor([[c.s] for c in cams], dtype=dt)
    t = torch.tensor([[c.tx, c.ty] for c in cams], dtype=dt)
    q = torch.tensor([c.q for c in cams], dtype=dt)
    # Everything in float64, rasterisation and shading included: float32 sums differ in
    # the last bits between CPUs (vector widths, FMA), and a pixel near a rounding
    # boundary of the uint8 quantisation, or a pixel centre on a triangle edge, then
    # came out differently on another machine (other bytes, another DVC hash). In
    # float64 such a flip needs a value within ~1e-13 of the boundary.
    vp = project_pixel_camera(verts, s, t, q, height, width)
    fv = verts.to(dt)[:, faces]  # (N, F, 3, 3)
    nrm = torch.linalg.cross(fv[:, :, 1] - fv[:, :, 0], fv[:, :, 2] - fv[:, :, 0])
    nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    nrm_cam = nrm @ quaternion_to_matrix(q).to(dt).transpose(1, 2)  # (N, F, 3)
    slot_of = {name: i for i, name in enumerate(looks[0].slots)}
    face_slot = torch.as_tensor(
        [slot_of[x] for x in shapes[0].face_slot], dtype=torch.long
    )
    colours = torch.as_tensor(
        np.stack([lk.colours for lk in looks]), dtype=dt
    )  # (N, K, 3)
    stripe_c = torch.as_tensor(np.stack([lk.stripe_colours for lk in looks]), dtype=dt)
    albedo = colours[:, face_slot]  # (N, F, 3)
    light = torch.as_tensor(np.stack([lk.light for lk in looks]), dtype=dt)
    ambient = torch.as_tensor([lk.ambient for lk in looks], dtype=dt)
    shade = lambert(nrm_cam, light, ambient)  # (N, F)
    shaded = (albedo * shade[..., None]).clamp(0.0, 1.0)
    out = rasterize_exact(vp, faces, face_colors=shaded, image_size=(height, width))
    rgb, alpha = out.rgb, out.alpha  # (N, 3, H, W), (N, 1, H, W)
    # per-pixel solid pattern at the canonical surface point under each pixel
    b, i, j = torch.nonzero(out.pix_to_face >= 0, as_tuple=True)
    f = out.pix_to_face[b, i, j]
    pts = (out.bary[b, i, j][:, :, None] * fv[b, f]).sum(1)  # (Q, 3)
    slot = face_slot[f]
    gain, stripe = solid_pattern(pts, b, slot, looks)
    striped = (stripe_c[b, slot] * shade[b, f][:, None]).clamp(0, 1)
    col = torch.where(stripe[:, None] > 0.5, striped, rgb[b, :, i, j]) * gain[:, None]
    rgb[b, :, i, j] = col.clamp(0, 1)
    image = rgb * alpha + backgrounds.to(dt) * (1 - alpha)
    return Rendered(image, alpha)


# ---------------------------------------------------------------------------- masks
def tight_bbox(mask: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) = (min col, min row, max col + 1, max row + 1) of a mask."""
    box = mask_bbox(mask)
    return (0.0, 0.0, 0.0, 0.0) if box is None else box


def coarse_mask(
    fine: np.ndarray, box, resolution: int, noise_px: float, rng: np.random.Generator
) -> np.ndarray:
    """A Mask R-CNN-like mask: box-relative ``resolution``^2 grid, upsampled, noisy.

    Args:
        fine: (H, W) bool, the exact mask.
        box: (x0, y0, x1, y1) detector box in pixels.
        resolution: the mask head resolution (28).
        noise_px: boundary displacement std in pixels.
        rng: generator for the box-relative displacement field.

    Returns:
        (H, W) bool.
    """
    h, w = fine.shape
    x0, y0, x1, y1 = (float(v) for v in box)
    bw, bh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    m = torch.as_tensor(fine, dtype=torch.float32)[None, None]
    sub = 4  # area average of sub x sub bilinear samples per cell
    g = (torch.arange(resolution * sub, dtype=torch.float32) + 0.5) / (resolution * sub)
    gx = (x0 + g * bw) * 2 / w - 1
    gy = (y0 + g * bh) * 2 / h - 1
    grid = torch.stack(torch.meshgrid(gy, gx, indexing="ij")[::-1], -1)[None]
    low = F.grid_sample(
        m, grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )
    low = F.avg_pool2d(low, sub)  # (1, 1, r, r)
    # paste back inside a window around the box: pixel centre -> box-relative
    # coordinate, displaced by a smooth random field
    pad = 4.0 * noise_px + 2.0
    wx0, wy0 = int(max(0, math.floor(x0 - pad))), int(max(0, math.floor(y0 - pad)))
    wx1, wy1 = int(min(w, math.ceil(x1 + pad))), int(min(h, math.ceil(y1 + pad)))
    out = np.zeros((h, w), dtype=bool)
    if wx1 <= wx0 or wy1 <= wy0:
        return out
    hh, ww = wy1 - wy0, wx1 - wx0
    yy, xx = torch.meshgrid(
        torch.arange(wy0, wy1, dtype=torch.float32) + 0.5,
        torch.arange(wx0, wx1, dtype=torch.float32) + 0.5,
        indexing="ij",
    )
    field = torch.as_tensor(rng.normal(0, 1, (2, 5, 5)), dtype=torch.float32)[None]
    field = F.interpolate(field, size=(hh, ww), mode="bilinear", align_corners=False)[0]
    field = field / field.std().clamp_min(1e-6) * noise_px  # (2, hh, ww) pixels
    u = ((xx + field[0]) - x0) / bw * 2 - 1
    v = ((yy + field[1]) - y0) / bh * 2 - 1
    up = F.grid_sample(
        low,
        torch.stack([u, v], -1)[None],
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )[0, 0]
    out[wy0:wy1, wx0:wx1] = (up >= 0.5).numpy()
    return out


def detections(
    image: str,
    category: str,
    fine: np.ndarray,
    params: SynthParams,
    rng: np.random.Generator,
) -> list[dict]:
    """The Mask R-CNN-like results of one image: the object plus distractors."""
    h, w = fine.shape
    x0, y0, x1, y1 = tight_bbox(fine)
    bw, bh = x1 - x0, y1 - y0
    jit = rng.normal(0, 0.03, 4) * np.array([bw, bh, bw, bh])
    box = (x0 - 1 + jit[0], y0 - 1 + jit[1], x1 + 1 + jit[2], y1 + 1 + jit[3])
    res, noise = params.coarse_mask_resolution, params.coarse_boundary_noise
    main = coarse_mask(fine, box, res, noise, rng)
    if not main.any():
        main = fine.copy()
    score = float(rng.uniform(0.75, 0.995))
    dets = [
        {
            "image": image,
            "category": category,
            "score": round(score, 4),
            "segmentation": encode_rle(main),
        }
    ]
    u = rng.random(3)
    if u[0] < 0.35:  # low-score same-category blob away from the object
        blob = _blob(h, w, (x0, y0, x1, y1), rng)
        if blob is not None:
            dets.append(
                {
                    "image": image,
                    "category": category,
                    "score": round(float(rng.uniform(0.05, 0.45)), 4),
                    "segmentation": encode_rle(blob),
                }
            )
    if u[1] < 0.2 and fine.sum() > 50:  # a fragment of the object, lower score
        frag = main.copy()
        if rng.random() < 0.5:
            frag[:, int(x0 + bw * rng.uniform(0.3, 0.6)) :] = False
        else:
            frag[int(y0 + bh * rng.uniform(0.3, 0.6)) :, :] = False
        if frag.any():
            dets.append(
                {
                    "image": image,
                    "category": category,
                    "score": round(float(rng.uniform(0.1, score - 0.05)), 4),
                    "segmentation": encode_rle(frag),
                }
            )
    if u[2] < 0.3:  # another category, sometimes scoring higher than the object
        others = [c for c in _DISTRACTOR_CATEGORIES if c != category]
        other = others[int(rng.integers(len(others)))]
        blob = (
            _blob(h, w, (x0, y0, x1, y1), rng)
            if rng.random() < 0.5
            else coarse_mask(fine, box, res, noise * 2, rng)
        )
        if blob is not None and blob.any():
            dets.append(
                {
                    "image": image,
                    "category": other,
                    "score": round(float(rng.uniform(0.3, 0.999)), 4),
                    "segmentation": encode_rle(blob),
                }
            )
    order = rng.permutation(len(dets))
    return [dets[k] for k in order]


def _blob(h: int, w: int, avoid, rng: np.random.Generator) -> np.ndarray | None:
    """An ellipse of 5-20 % of the image size whose centre is outside ``avoid``."""
    x0, y0, x1, y1 = avoid
    for _ in range(8):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        if not (x0 <= cx <= x1 and y0 <= cy <= y1):
            break
    else:
        return None
    ax, ay = rng.uniform(0.05, 0.2) * w, rng.uniform(0.05, 0.2) * h
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    return ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1.0


# ---------------------------------------------------------------------------- writing
def _png(path: Path, array: np.ndarray) -> None:
    Image.fromarray(array).save(path, format="PNG", compress_level=PNG_COMPRESS_LEVEL)


def _generate(
    out_dir: str | Path,
    family: str,
    params: SynthParams,
    progress: bool = True,
    batch_size: int = RENDER_BATCH,
) -> dict:
    # one torch thread while generating: float reductions then do not depend on the
    # thread count, so the bytes are the same on any machine (restored afterwards)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with atomic_dir(out_dir) as tmp:  # a failed run leaves the old output
            return _generate_unpinned(tmp, family, params, progress, batch_size)
    finally:
        torch.set_num_threads(threads)


def _generate_unpinned(
    tmp: Path,
    family: str,
    params: SynthParams,
    progress: bool,
    batch_size: int,
) -> dict:
    mask_dirs = ["pointrend", "maskrcnn"] + (["gt"] if family == "cub" else [])
    for d in ["images", "shapes"] + [f"masks/{m}" for m in mask_dirs]:
        (tmp / d).mkdir(parents=True)
    H, W = params.image_height, params.image_width
    gs = groups(family, params)
    rows: list[dict] = []
    dets: list[dict] = []
    bar = tqdm(
        total=sum(g.count for g in gs),
        desc=f"synth {family}",
        disable=not progress,
        unit="img",
    )
    for g in gs:
        split_rng = instance_rng(
            params.seed, family, g.cat_index, g.subcategory, 0, stream=9
        )
        splits = split_assignment(g.count, params, split_rng)
        for b0 in range(0, g.count, batch_size):
            idx = list(range(b0, min(g.count, b0 + batch_size)))
            shapes, looks, cams, bgs = [], [], [], []
            for i in idx:
                rs = [
                    instance_rng(params.seed, family, g.cat_index, g.subcategory, i, k)
                    for k in range(5)
                ]
                sh = build_shape(g, rs[0])
                slots = tuple(dict.fromkeys(sh.face_slot.tolist()))
                fixed = (
                    bird_colours(g.subcategory, slots, rs[1])
                    if family == "cub"
                    else None
                )
                looks.append(
                    sample_appearance(g.category, g.subtype_name, slots, rs[1], fixed)
                )
                cam, _ = sample_camera(sh.verts, H, W, rs[2])
                shapes.append(sh)
                cams.append(cam)
                bgs.append(background(H, W, rs[3]))
            ren = render_scenes(shapes, looks, cams, torch.stack(bgs), H, W)
            imgs = (
                (ren.image.clamp(0, 1) * 255 + 0.5)
                .to(torch.uint8)
                .permute(0, 2, 3, 1)
                .numpy()
            )
            alphas = ren.alpha[:, 0].numpy() > 0.5
            for k, i in enumerate(idx):
                iid = instance_id(g, i)
                fine = alphas[k]
                image_rel = f"images/{iid}.png"
                _png(tmp / image_rel, imgs[k])
                _png(
                    tmp / "masks" / "pointrend" / f"{iid}.png",
                    fine.astype(np.uint8) * 255,
                )
                if family == "cub":
                    _png(
                        tmp / "masks" / "gt" / f"{iid}.png", fine.astype(np.uint8) * 255
                    )
                write_npz(
                    tmp / "shapes" / f"{iid}.npz",
                    verts=shapes[k].verts.astype(np.float32),
                    faces=shapes[k].faces.astype(np.int64),
                )
                mrng = instance_rng(
                    params.seed, family, g.cat_index, g.subcategory, i, 4
                )
                dets += detections(image_rel, g.category, fine, params, mrng)
                x0, y0, x1, y1 = tight_bbox(fine)
                c = cams[k]
                touches = bool(
                    fine[0].any()
                    or fine[-1].any()
                    or fine[:, 0].any()
                    or fine[:, -1].any()
                )
                rows.append({
                    "id": iid, "image": image_rel, "width": W, "height": H,
                    "category": g.category, "subcategory": g.subcategory, "split": splits[i],
                    "bbox_x0": x0, "bbox_y0": y0, "bbox_x1": x1, "bbox_y1": y1,
                    "cam_s": c.s, "cam_tx": c.tx, "cam_ty": c.ty, "cam_qw": c.q[0],
                    "cam_qx": c.q[1], "cam_qy": c.q[2], "cam_qz": c.q[3], "shape_id": iid,
                    "truncated": touches, "occluded": False, "difficult": False,
                })  # fmt: skip
                bar.update(1)
    bar.close()
    rows.sort(key=lambda r: r["id"])
    write_manifest(tmp / "manifest.parquet", manifest_frame(rows))
    with open(tmp / "masks" / "maskrcnn" / "instances.json", "w") as fh:
        json.dump(dets, fh, separators=(",", ":"))
    meta = _meta(family, params, rows)
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    return meta


def _meta(family: str, params: SynthParams, rows: list[dict]) -> dict:
    counts: dict[str, dict[str, int]] = {}
    for r in rows:
        c = counts.setdefault(r["category"], {s: 0 for s in schema.SPLITS})
        c[r["split"]] += 1
    if family == "p3d":
        names = {c: list(P3D_SUBTYPE_NAMES[c]) for c in schema.P3D_CLASSES}
    else:
        names = {"bird": list(schema.CUB_SHAPE_TYPES)}
    return {
        "format_version": schema.FORMAT_VERSION,
        "kind": "source",
        "dataset": f"synthetic-{family}",
        "made_by": f"pipeline.data.synth.generate_{family}",
        "params": asdict(params),
        "counts": counts,
        "num_instances": len(rows),
        "subcategory_names": names,
        "mask_sources": ["pointrend", "maskrcnn"] + (["gt"] if family == "cub" else []),
        "canonical_frame": "x left-right (symmetry plane x=0), y down, z back (front toward -z); "
        "bbox centred at 0, largest side 0.9",
        "camera": "pixel units: u = cam_s*(R v)_x + cam_tx, v = cam_s*(R v)_y + cam_ty",
        "maskrcnn_choice_rule": "detections of the object's category; max box IoU with the bbox",
    }


def generate_p3d(
    out_dir: str | Path, params: SynthParams, progress: bool = True
) -> dict:
    """Write the Pascal-like source collection (12 categories, 79 sub-types).

    Args:
        out_dir: target folder (replaced atomically).
        params: sizes, resolution, seed and mask settings; ``p3d_per_subtype``
            instances per sub-type over all splits.
        progress: show a tqdm bar.

    Returns:
        The collection's ``meta.json`` content (counts per category and split,
        params, sub-type names, ...).
    """
    return _generate(out_dir, "p3d", params, progress)


def generate_cub(
    out_dir: str | Path, params: SynthParams, progress: bool = True
) -> dict:
    """Write the CUB-like source collection (birds of the 14 has_shape types).

    Args:
        out_dir: target folder (replaced atomically).
        params: ``cub_per_shape_type`` birds per type over all splits, etc.
        progress: show a tqdm bar.

    Returns:
        The collection's ``meta.json`` content (counts per category and split,
        params, sub-type names, ...).
    """
    return _generate(out_dir, "cub", params, progress)


def generate(
    out_dir: str | Path, family: str, params: SynthParams, progress: bool = True
) -> dict:
    """``generate_p3d`` (family "p3d") or ``generate_cub`` (family "cub").

    Returns:
        The collection's ``meta.json`` content.

    Raises:
        ValueError: unknown family.
    """
    if family not in FAMILIES:
        raise ValueError(f"family: expected one of {FAMILIES}, got {family!r}")
    return _generate(out_dir, family, params, progress)
