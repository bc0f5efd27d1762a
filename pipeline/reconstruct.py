"""Reconstruct textured meshes from a user's own images with a trained checkpoint.

Python API: ``reconstruct(model, image, bbox=None, mask=None) -> Reconstruction`` and
``export(rec, out_dir)``; the CLI ``python -m pipeline reconstruct`` runs
``reconstruct_files`` over files and folders with batched inference.

Per image it writes ``mesh.glb`` (textured, binary glTF), ``mesh.obj`` + ``mesh.mtl``
+ ``texture.png``, ``pose.json`` (s, t, q and azimuth / elevation / roll in degrees),
``meanshape_weights.json`` and ``turntable.png`` (5 rotations).

Texture coordinates: the texture is indexed by the spherical UV of the reference
sphere (``u = atan2(y, x) / pi``, ``v = 2 acos(z / |p|) / pi - 1``). Faces that cross
the seam get their negative-u corners duplicated at ``u + 2`` (the texture repeats,
the glTF default), and corners at the poles take the mean u of their face, so the
exported mesh has ``V + extra`` vertices (``Reconstruction.num_export_verts``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image, UnidentifiedImageError

from pipeline.evaluate import render_turntable
from pipeline.geometry import quaternion_to_euler
from pipeline.model import MCMR

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".gif", ".ppm"}
MAX_PIXELS = 64_000_000  # refuse larger images (decompression bombs, 8k x 8k)


class ReconstructError(ValueError):
    """A bad input file, bbox or mask; the message names the file."""


@dataclass
class Reconstruction:
    """One reconstructed object.

    Attributes:
        verts: (V, 3) float, predicted shape in the canonical frame.
        faces: (F, 3) long.
        texture: (3, Ht, Wt) float in [0, 1], spherical-UV texture image.
        sphere_verts: (V, 3) float, reference sphere (texture coordinates).
        s: scale; t: (2,) translation; q: (4,) quaternion (w, x, y, z), in the crop's
            normalised coordinates.
        weights: (S,) meanshape weights.
        crop_box: (x0, y0, x1, y1) square crop in source pixels.
        source: the input file, when there is one.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    texture: torch.Tensor
    sphere_verts: torch.Tensor
    s: float
    t: list[float]
    q: list[float]
    weights: list[float]
    crop_box: tuple[float, float, float, float]
    source: Optional[str] = None

    def pose(self) -> dict:
        """Camera and viewpoint angles (degrees) as a JSON-ready dict."""
        az, el, roll = quaternion_to_euler(torch.tensor(self.q)[None])
        return {
            "s": self.s, "t": self.t, "q_wxyz": self.q,
            "azimuth_deg": math.degrees(float(az)), "elevation_deg": math.degrees(float(el)),
            "roll_deg": math.degrees(float(roll)), "crop_box_xyxy": list(self.crop_box),
            "convention": "p = s * (R(q) v)[:2] + t in the crop's [-1, 1] coordinates, x right, y down",
        }


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Decode a user image to (H, W, 3) float32 in [0, 1].

    Grey, palette, RGBA (composited on black, as the crops' background) and 16-bit
    images are converted; an image above ``MAX_PIXELS`` or an unreadable / empty file
    raises :class:`ReconstructError` naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise ReconstructError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise ReconstructError(f"{path}: empty file")
    try:
        with Image.open(path) as im:
            if im.width * im.height > MAX_PIXELS:
                raise ReconstructError(
                    f"{path}: image too large ({im.width} x {im.height} > {MAX_PIXELS} pixels); downscale it first"
                )
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                a = np.asarray(im, dtype=np.float32)
                hi = 65535.0 if im.mode.startswith("I;16") or a.max() > 255 else 255.0
                a = np.repeat((a / hi)[..., None], 3, -1)
            elif im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                rgba = np.asarray(im.convert("RGBA"), dtype=np.float32) / 255.0
                a = rgba[..., :3] * rgba[..., 3:]
            else:
                a = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    except ReconstructError:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise ReconstructError(f"{path}: not a readable image ({e})") from None
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ReconstructError(f"{path}: image has no pixels")
    return np.ascontiguousarray(a[..., :3])


def mask_bbox(mask: np.ndarray, name: str = "mask") -> tuple[float, float, float, float]:
    """Tight bbox (x0, y0, x1, y1) of a binary mask, continuous pixel coordinates."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise ReconstructError(f"{name}: mask is empty")
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def crop_image(image: np.ndarray, bbox: Optional[Sequence[float]], size: int, name: str = "image",
               pad_factor: float = 0.05) -> tuple[torch.Tensor, tuple[float, float, float, float]]:
    """Square crop around ``bbox`` (padded), zero fill outside, resized to ``size``.

    Args:
        image: (H, W, 3) float.
        bbox: (x0, y0, x1, y1) source pixels, or None = the whole image.
        size: output side R.
        name: for error messages.
        pad_factor: padding as in preprocessing.

    Returns:
        (3, R, R) float crop and the square box (x0, y0, x1, y1).
    """
    h, w = image.shape[:2]
    if bbox is None:
        bbox = (0.0, 0.0, float(w), float(h))
    x0, y0, x1, y1 = (float(v) for v in bbox)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise ReconstructError(f"{name}: bad bbox {tuple(bbox)} (need x0 < x1, y0 < y1)")
    if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h or x0 < -0.5 * w or y0 < -0.5 * h or x1 > 1.5 * w or y1 > 1.5 * h:
        raise ReconstructError(f"{name}: bbox {tuple(bbox)} lies outside the {w} x {h} image")
    bw, bh = x1 - x0, y1 - y0
    x0, x1, y0, y1 = x0 - pad_factor * bw, x1 + pad_factor * bw, y0 - pad_factor * bh, y1 + pad_factor * bh
    side = max(x1 - x0, y1 - y0)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    box = (cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2)
    img = torch.from_numpy(image).permute(2, 0, 1)[None]  # (1, 3, H, W)
    # Sample the crop with an affine grid (zeros outside), area-like via antialias resize first.
    scale = side / size
    if scale > 2:
        small = F.interpolate(img, size=(max(1, round(h / scale * 2)), max(1, round(w / scale * 2))),
                              mode="bilinear", antialias=True, align_corners=False)
    else:
        small = img
    gx = (torch.arange(size, dtype=torch.float32) + 0.5) / size * side + box[0]  # source pixels
    gy = (torch.arange(size, dtype=torch.float32) + 0.5) / size * side + box[1]
    yy, xx = torch.meshgrid(gy, gx, indexing="ij")
    grid = torch.stack([2 * xx / w - 1, 2 * yy / h - 1], -1)[None]  # (1, R, R, 2)
    crop = F.grid_sample(small, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return crop[0].clamp(0, 1), box


@torch.no_grad()
def reconstruct_batch(model: MCMR, crops: torch.Tensor, boxes, sources=None) -> list[Reconstruction]:
    """Run the model on prepared crops.

    Args:
        model: the trained model (eval mode is set here).
        crops: (N, 3, R, R) float in [0, 1].
        boxes: N crop boxes.
        sources: N file names (or None).

    Returns:
        N :class:`Reconstruction`.
    """
    model.eval()
    device = next(model.parameters()).device
    out = model(crops.to(device))
    recs = []
    for i in range(crops.shape[0]):
        recs.append(Reconstruction(
            verts=out.verts[i].cpu(), faces=model.faces.cpu(), texture=out.texture[i].cpu(),
            sphere_verts=model.sphere_verts.cpu(), s=float(out.cam.s[i, 0]), t=out.cam.t[i].tolist(),
            q=out.cam.q[i].tolist(), weights=out.weights[i].tolist(), crop_box=tuple(boxes[i]),
            source=None if sources is None else str(sources[i]),
        ))
    return recs


def reconstruct(model: MCMR, image, bbox: Optional[Sequence[float]] = None, mask=None) -> Reconstruction:
    """Reconstruct one image (a path, an (H, W, 3) array in [0, 1] / uint8, or a PIL image).

    Args:
        model: trained :class:`MCMR`.
        image: the input.
        bbox: (x0, y0, x1, y1) in source pixels; default the mask's bbox or the image.
        mask: optional (H, W) binary mask (or its path) giving the bbox.

    Returns:
        :class:`Reconstruction`.
    """
    name = str(image) if isinstance(image, (str, os.PathLike)) else "image"
    arr = _as_array(image, name)
    bbox = _bbox_from(arr, bbox, mask, name)
    crop, box = crop_image(arr, bbox, model.config.image_size, name)
    return reconstruct_batch(model, crop[None], [box], [name])[0]


def _as_array(image, name: str) -> np.ndarray:
    if isinstance(image, (str, os.PathLike)):
        return load_image(image)
    if isinstance(image, Image.Image):
        return np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, -1)
    if a.ndim != 3 or a.shape[-1] not in (3, 4):
        raise ReconstructError(f"{name}: expected an (H, W, 3) image, got shape {a.shape}")
    a = a[..., :3]
    return (a.astype(np.float32) / 255.0) if a.dtype == np.uint8 else a.astype(np.float32)


def _bbox_from(arr: np.ndarray, bbox, mask, name: str):
    if bbox is not None:
        return bbox
    if mask is None:
        return None
    if isinstance(mask, (str, os.PathLike)):
        m = load_image(mask)[..., 0] > 0.5
        mname = str(mask)
    else:
        m, mname = np.asarray(mask) > 0.5 if np.asarray(mask).dtype != bool else np.asarray(mask), "mask"
    if m.shape[:2] != arr.shape[:2]:
        raise ReconstructError(f"{mname}: mask is {m.shape[1]} x {m.shape[0]}, image {name} is {arr.shape[1]} x {arr.shape[0]}")
    return mask_bbox(m, mname)


def export_uv(verts: torch.Tensor, faces: torch.Tensor, sphere: torch.Tensor):
    """Seam-safe per-vertex UVs for export (module docstring).

    Returns:
        verts_out (V2, 3), faces_out (F, 3), uv (V2, 2) in [0, 2] x [0, 1] (OBJ v up).
    """
    p = sphere / sphere.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    u = torch.atan2(p[:, 1], p[:, 0]) / math.pi  # (V,) in [-1, 1]
    v = 2 * torch.acos(p[:, 2].clamp(-1, 1)) / math.pi - 1  # -1 = +Z pole = top row
    fu = u[faces].clone()  # (F, 3)
    pole = (p[faces, 2].abs() > 1 - 1e-6)
    cross = (fu.max(1).values - fu.min(1).values) > 1.0
    fu[cross] = torch.where(fu[cross] < 0, fu[cross] + 2, fu[cross])
    for k in range(3):  # pole corners: mean u of the other two corners
        others = [j for j in range(3) if j != k]
        fu[pole[:, k], k] = fu[pole[:, k]][:, others].mean(1)
    fv = v[faces]
    # Corners whose (u) differs from the vertex's own u need their own vertex.
    new_verts, new_uv, new_faces = [verts], [torch.stack([u, v], -1)], faces.clone()
    key_to_index: dict[tuple[int, float], int] = {}
    nxt = verts.shape[0]
    changed = (fu - u[faces]).abs() > 1e-7
    for f, k in changed.nonzero().tolist():
        vid = int(faces[f, k])
        key = (vid, round(float(fu[f, k]), 6))
        if key not in key_to_index:
            key_to_index[key] = nxt
            new_verts.append(verts[vid][None])
            new_uv.append(torch.tensor([[float(fu[f, k]), float(fv[f, k])]]))
            nxt += 1
        new_faces[f, k] = key_to_index[key]
    uv = torch.cat(new_uv)
    uv_tex = torch.stack([(uv[:, 0] + 1) / 2, 1 - (uv[:, 1] + 1) / 2], -1)  # OBJ: v = 0 at the bottom
    return torch.cat(new_verts), new_faces, uv_tex


def _atomic_dir(target: Path):
    target.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.tmp-"))


def export(rec: Reconstruction, out_dir: str | os.PathLike, turntable_size: int = 256) -> Path:
    """Write the mesh files, pose, weights and turntable of one reconstruction (atomically).

    Returns:
        The folder.
    """
    import trimesh

    out_dir = Path(out_dir)
    tmp = _atomic_dir(out_dir)
    try:
        verts, faces, uv = export_uv(rec.verts, rec.faces, rec.sphere_verts)
        tex = Image.fromarray((rec.texture.permute(1, 2, 0).clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8))
        tex.save(tmp / "texture.png")
        material = trimesh.visual.material.SimpleMaterial(image=tex)
        visual = trimesh.visual.TextureVisuals(uv=uv.numpy(), image=tex, material=material)
        mesh = trimesh.Trimesh(verts.numpy(), faces.numpy(), visual=visual, process=False)
        (tmp / "mesh.glb").write_bytes(mesh.export(file_type="glb"))
        obj = mesh.export(file_type="obj", mtl_name="mesh.mtl", include_texture=True, return_texture=True)
        if isinstance(obj, tuple):
            obj_text, files = obj
            for fname, data in files.items():
                if fname.endswith(".mtl"):
                    data = data.replace(b"map_Kd material_0.png", b"map_Kd texture.png") if isinstance(data, bytes) else data
                    (tmp / "mesh.mtl").write_bytes(data if isinstance(data, bytes) else data.encode())
        else:
            obj_text = obj
        (tmp / "mesh.obj").write_text(obj_text if isinstance(obj_text, str) else obj_text.decode())
        (tmp / "pose.json").write_text(json.dumps(rec.pose(), indent=2))
        (tmp / "meanshape_weights.json").write_text(json.dumps(
            {"weights": rec.weights, "argmax": int(np.argmax(rec.weights))}, indent=2))
        views = render_turntable(rec.verts[None], rec.faces, turntable_size, texture=rec.texture[None],
                                 sphere_verts=rec.sphere_verts)[0]  # (5, 3, H, W)
        strip = torch.cat(list(views), dim=2).permute(1, 2, 0).numpy()
        Image.fromarray((strip * 255 + 0.5).astype(np.uint8)).save(tmp / "turntable.png")
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def expand_inputs(inputs: Iterable[str | os.PathLike]) -> list[Path]:
    """Files as given, folders expanded to their image files (sorted)."""
    out = []
    for x in inputs:
        p = Path(x)
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
        else:
            out.append(p)
    return out


def reconstruct_files(model: MCMR, inputs: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                      bboxes: Optional[dict[str, Sequence[float]]] = None,
                      masks: Optional[dict[str, str]] = None, batch_size: int = 8,
                      progress: bool = True) -> tuple[list[Path], list[tuple[str, str]]]:
    """Reconstruct many files with batched inference; bad files are reported, not fatal.

    Args:
        model: trained model (on its device).
        inputs: files and folders.
        out_dir: one sub-folder per image (its stem; duplicates get a suffix).
        bboxes: file -> bbox; masks: file -> mask path.
        batch_size: images per forward pass.
        progress: tqdm bar.

    Returns:
        (written folders, [(file, error message)]).
    """
    from tqdm import tqdm

    files = expand_inputs(inputs)
    out_dir = Path(out_dir)
    done, failed = [], []
    names: dict[str, int] = {}
    size = model.config.image_size
    bar = tqdm(total=len(files), desc="reconstruct", disable=not progress)
    for start in range(0, len(files), batch_size):
        chunk = files[start : start + batch_size]
        crops, boxes, ok = [], [], []
        for f in chunk:
            try:
                arr = load_image(f)
                bbox = _bbox_from(arr, (bboxes or {}).get(str(f)), (masks or {}).get(str(f)), str(f))
                crop, box = crop_image(arr, bbox, size, str(f))
                crops.append(crop), boxes.append(box), ok.append(f)
            except ReconstructError as e:
                failed.append((str(f), str(e)))
        if crops:
            for f, rec in zip(ok, reconstruct_batch(model, torch.stack(crops), boxes, ok)):
                stem = f.stem
                names[stem] = names.get(stem, 0) + 1
                sub = stem if names[stem] == 1 else f"{stem}_{names[stem]}"
                done.append(export(rec, out_dir / sub))
        bar.update(len(chunk))
    bar.close()
    return done, failed
