"""Reconstruct textured meshes from a user's own images with a trained checkpoint.

Python API: ``reconstruct(model, image, bbox=None, mask=None) -> Reconstruction`` and
``export(rec, out_dir)``; the CLI ``python -m pipeline reconstruct`` runs
``reconstruct_files`` over files and folders with batched inference.

Per image it writes ``mesh.glb`` (textured, binary glTF), ``mesh.obj`` + ``mesh.mtl``
+ ``texture.png``, ``pose.json`` (camera, viewpoint angles in degrees, crop box),
``meanshape_weights.json`` and ``turntable.png`` (5 rotations side by side).

Input. Images are decoded with their EXIF orientation applied (what a photo viewer
shows, so a bbox or mask drawn there lines up). Grey, palette and CMYK images become
RGB; 16-bit images are scaled by 65535; transparent images (RGBA, LA, palette with
transparency) are composited on black, the value the crops have outside the image.
The crop follows preprocessing exactly (:func:`pipeline.data.preprocess.square_box`
and the same PIL bilinear resize on 8-bit RGB), with the *train / validation* padding
:data:`PAD_FACTOR` = 0.05 around a bbox (from ``--bbox``, or the tight box of
``--mask``). The official test crops use no padding, but they come from annotated
boxes; a user's box comes from a detector or by hand, and the network was trained
on 0.05-padded crops, so we pad like the training / validation data. Without a bbox
the whole image is the box, squared around its centre, unpadded.

Mesh frame. The model's canonical frame is the camera's (x right, y down, z away from
the viewer). glTF (and most OBJ viewers) are y-up with the viewer on +z, so the
exported files hold ``diag(1, -1, -1) @ v`` (a 180 degree turn about x: a proper
rotation, winding and outward normals are kept); a default glTF viewer then shows
the object as the model's identity camera sees it. ``pose.json`` gives the camera
of the *exported* vertices (``q_wxyz``, so ``project(mesh_verts, s, t, q)`` is the
model's projection) and the model-frame ``q_wxyz_model``; ``s_px`` / ``t_px`` are the
same camera in source pixels (``u = s_px (R v)_x + t_px_x``, 0 = left image edge).

Texture coordinates (seam-safe). The texture is indexed by the spherical UV of the
reference sphere (``u = atan2(y, x) / pi``, ``v = 2 acos(z / |p|) / pi - 1``,
``grid_sample(align_corners=True)``: u = -1 and u = +1 are the centres of the first
and last columns, which lie on the same meridian). ``texture.png`` is the model's
texture without its last column, so it tiles with period one image width, and the
exported texel centres match the model's. Faces crossing the seam get their
negative-u corners duplicated at ``u + 2`` (one period further; glTF's default
sampler and OBJ viewers repeat the texture), and corners at the poles (where u is
undefined) take the mean u of their face's other corners, so the exported mesh has
``V + extra`` vertices (``Reconstruction.num_export_verts``); its first ``V`` rows are
the model's vertices. ``vt`` is the OBJ / trimesh convention (v = 0 at the bottom of
the image); trimesh writes glTF's top-down ``1 - v``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from pipeline.atomic import atomic_dir
from pipeline.data import boxes
from pipeline.data.errors import DataError
from pipeline.data.images import (
    open_user_image,
    read_user_image,
    read_user_mask,
    user_image_array,
)
from pipeline.geometry import hamilton_product, quaternion_to_euler
from pipeline.meshio import write_obj
from pipeline.model import MCMR
from pipeline.render import render_turntable

IMAGE_SUFFIXES = {
    ".png",
    ".jpg",
    ".jpeg",
    ".bmp",
    ".tif",
    ".tiff",
    ".webp",
    ".gif",
    ".ppm",
}
PAD_FACTOR = 0.05  # bbox padding: train / validation crops (module docstring)
# Canonical (y down, z away) -> export (y up, z toward the viewer): 180 deg about x.
EXPORT_AXES = (1.0, -1.0, -1.0)
_Q_EXPORT = (0.0, 1.0, 0.0, 0.0)  # (w, x, y, z) of that rotation


class ReconstructError(ValueError):
    """A bad input file, bbox or mask; the message names the file."""


@dataclass
class Reconstruction:
    """One reconstructed object.

    Attributes:
        verts: (V, 3) float, predicted shape in the canonical (model) frame.
        faces: (F, 3) long.
        texture: (3, Ht, Wt) float in [0, 1], spherical-UV texture image.
        sphere_verts: (V, 3) float, reference sphere (texture coordinates).
        s: scale; t: (2,) translation; q: (4,) quaternion (w, x, y, z), in the crop's
            normalised coordinates, for ``verts``.
        weights: (S,) meanshape weights.
        crop_box: (x0, y0, x1, y1) square crop in source pixels.
        source: the input file, when there is one.
        image_size: (width, height) of the source image, when known.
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
    source: str | None = None
    image_size: tuple[int, int] | None = None

    @property
    def num_export_verts(self) -> int:
        """Vertex count of the exported mesh (V plus seam / pole duplicates)."""
        return int(export_uv(self.verts, self.faces, self.sphere_verts)[0].shape[0])

    def pose(self) -> dict:
        """Camera and viewpoint angles (degrees) as a JSON-ready dict (module docstring)."""
        q_model = torch.tensor(self.q, dtype=torch.float64)
        q_export = hamilton_product(
            q_model, torch.tensor(_Q_EXPORT, dtype=torch.float64)
        )
        az, el, roll = quaternion_to_euler(q_model[None].float())
        x0, y0, x1, _ = self.crop_box
        half = (x1 - x0) / 2
        return {
            "s": self.s,
            "t": list(self.t),
            "q_wxyz": q_export.tolist(),
            "q_wxyz_model": list(self.q),
            "s_px": self.s * half,
            "t_px": [x0 + (self.t[0] + 1) * half, y0 + (self.t[1] + 1) * half],
            "azimuth_deg": math.degrees(float(az)),
            "elevation_deg": math.degrees(float(el)),
            "roll_deg": math.degrees(float(roll)),
            "crop_box_xyxy": list(self.crop_box),
            "image_size_wh": None if self.image_size is None else list(self.image_size),
            "source": self.source,
            "convention": (
                "p = s * (R(q) v)[:2] + t in the crop's [-1, 1] coordinates (x right, y down); "
                "source pixel = crop_box[:2] + (p + 1) / 2 * side, i.e. s_px * (R(q) v)[:2] + t_px; "
                "q_wxyz is for the exported mesh (y up), q_wxyz_model for the model frame "
                "(y down) = q_wxyz * (0, 1, 0, 0); angles are of q_wxyz_model"
            ),
        }


# ----------------------------------------------------------------------------- input


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Decode a user image to (H, W, 3) float32 in [0, 1].

    See :func:`pipeline.data.images.read_user_image` (grey, palette, CMYK, RGBA over
    black and 16-bit images are converted; the EXIF orientation is applied).

    Raises:
        ReconstructError: an unreadable, empty or too large file, naming it.
    """
    try:
        return read_user_image(path)
    except DataError as e:
        raise ReconstructError(str(e)) from None


def _decode(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8, or float32 in [0, 1] for 16-bit / float images."""
    try:
        return user_image_array(open_user_image(path))
    except DataError as e:
        raise ReconstructError(str(e)) from None


def load_mask(path: str | os.PathLike) -> np.ndarray:
    """Read a mask image (0/255 or 0/1, any depth; alpha if it has one) as (H, W) bool.

    Raises:
        ReconstructError: an unreadable, empty or too large file, naming it.
    """
    try:
        return read_user_mask(path)
    except DataError as e:
        raise ReconstructError(str(e)) from None


def mask_bbox(
    mask: np.ndarray, name: str = "mask"
) -> tuple[float, float, float, float]:
    """Tight bbox (x0, y0, x1, y1) of a binary mask, continuous pixel coordinates."""
    box = boxes.mask_bbox(np.asarray(mask, dtype=bool))
    if box is None:
        raise ReconstructError(f"{name}: mask is empty")
    return box


def crop_image(
    image: np.ndarray,
    bbox: Sequence[float] | None,
    size: int,
    name: str = "image",
    pad_factor: float = PAD_FACTOR,
) -> tuple[torch.Tensor, tuple[float, float, float, float]]:
    """Square crop around ``bbox`` as preprocessing makes it, zero fill outside.

    The box is :func:`pipeline.data.boxes.square_box` (padded by ``pad_factor``,
    squared, whole pixels); the crop is :func:`pipeline.data.boxes.crop_square` of
    the 8-bit image (PIL's antialiased bilinear resize), the function preprocessing
    uses, so crop pixel centre ``j`` lies at source ``x0 + (j + 0.5) * side / size``.

    Args:
        image: (H, W, 3) uint8, or float in [0, 1] (quantised to 8 bits, like the
            training crops).
        bbox: (x0, y0, x1, y1) source pixels, or None = the whole image (unpadded).
        size: output side R.
        name: for error messages.
        pad_factor: padding of a given bbox, a fraction of its width / height per side.

    Returns:
        (3, R, R) float crop in [0, 1] and the square box (x0, y0, x1, y1).

    Raises:
        ReconstructError: a non-finite or empty bbox, or one that misses the image.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ReconstructError(
            f"{name}: expected an (H, W, 3) image, got shape {image.shape}"
        )
    h, w = image.shape[:2]
    if bbox is None:
        bbox, pad_factor = (0.0, 0.0, float(w), float(h)), 0.0
    try:
        x0, y0, x1, y1 = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise ReconstructError(
            f"{name}: bad bbox {bbox!r} (need x0,y0,x1,y1)"
        ) from None
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise ReconstructError(
            f"{name}: bad bbox {tuple(bbox)} (need x0 < x1, y0 < y1)"
        )
    if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
        raise ReconstructError(
            f"{name}: bbox {tuple(bbox)} lies outside the {w} x {h} image"
        )
    box = boxes.square_box((x0, y0, x1, y1), pad_factor)
    if image.dtype != np.uint8:
        image = (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
    pil = Image.fromarray(np.ascontiguousarray(image), mode="RGB")
    crop = boxes.crop_square(pil, box, size)  # (R, R, 3)
    out = torch.from_numpy(crop.copy()).permute(2, 0, 1).float() / 255.0
    return out, tuple(float(b) for b in box)


# ----------------------------------------------------------------------------- model


@torch.no_grad()  # not inference_mode: callers may edit the returned tensors in place
def reconstruct_batch(
    model: MCMR, crops: torch.Tensor, boxes, sources=None, image_sizes=None
) -> list[Reconstruction]:
    """Run the model on prepared crops.

    Args:
        model: the trained model (eval mode is set here).
        crops: (N, 3, R, R) float in [0, 1].
        boxes: N crop boxes.
        sources: N file names (or None).
        image_sizes: N source (width, height) (or None).

    Returns:
        N :class:`Reconstruction`.

    Raises:
        ReconstructError: the model predicted non-finite values (names the source).
    """
    model.eval()
    device = next(model.parameters()).device
    out = model(crops.to(device))
    faces, sphere = model.faces.cpu(), model.sphere_verts.cpu()
    recs = []
    for i in range(crops.shape[0]):
        name = "image" if sources is None else str(sources[i])
        parts = (out.verts[i], out.texture[i], out.cam.s[i], out.cam.t[i], out.cam.q[i])
        if not all(bool(torch.isfinite(x).all()) for x in parts):
            raise ReconstructError(f"{name}: the model predicted non-finite values")
        recs.append(
            Reconstruction(
                verts=out.verts[i].float().cpu().clone(),
                faces=faces,
                texture=out.texture[i].float().cpu().clone(),
                sphere_verts=sphere,
                s=float(out.cam.s[i, 0]),
                t=out.cam.t[i].tolist(),
                q=out.cam.q[i].tolist(),
                weights=out.weights[i].tolist(),
                crop_box=tuple(boxes[i]),
                source=None if sources is None else str(sources[i]),
                image_size=None if image_sizes is None else tuple(image_sizes[i]),
            )
        )
    return recs


def reconstruct(
    model: MCMR, image, bbox: Sequence[float] | None = None, mask=None
) -> Reconstruction:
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
    size = (arr.shape[1], arr.shape[0])
    return reconstruct_batch(model, crop[None], [box], [name], [size])[0]


def _as_array(image, name: str) -> np.ndarray:
    if isinstance(image, (str, os.PathLike)):
        return _decode(image)
    if isinstance(image, Image.Image):
        return user_image_array(image)
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, -1)
    if a.ndim != 3 or a.shape[-1] not in (3, 4):
        raise ReconstructError(
            f"{name}: expected an (H, W, 3) image, got shape {a.shape}"
        )
    if a.shape[-1] == 4:  # straight alpha over black, as for files
        alpha = a[..., 3:].astype(np.float32) / (255.0 if a.dtype == np.uint8 else 1.0)
        a = a[..., :3].astype(np.float32) * alpha
        return (a / 255.0 if image.dtype == np.uint8 else a).astype(np.float32)
    return a if a.dtype == np.uint8 else a.astype(np.float32)


def _bbox_from(arr: np.ndarray, bbox, mask, name: str):
    if bbox is not None:
        return bbox
    if mask is None:
        return None
    if isinstance(mask, (str, os.PathLike)):
        m, mname = load_mask(mask), str(mask)
    else:
        a = np.asarray(mask)
        m, mname = (a if a.dtype == bool else a > 0.5), "mask"
    if m.shape[:2] != arr.shape[:2]:
        raise ReconstructError(
            f"{mname}: mask is {m.shape[1]} x {m.shape[0]} but image {name} is "
            f"{arr.shape[1]} x {arr.shape[0]}"
        )
    return mask_bbox(m, mname)


# ----------------------------------------------------------------------------- export


def export_uv(
    verts: torch.Tensor,
    faces: torch.Tensor,
    sphere: torch.Tensor,
    texture_hw: tuple[int, int] | None = None,
):
    """Seam-safe per-vertex UVs for export (module docstring).

    Args:
        verts: (V, 3) float.
        faces: (F, 3) long.
        sphere: (V, 3) float, the reference sphere.
        texture_hw: (Ht, Wt) of the model texture; with it the UVs hit the texel
            centres of the exported texture (:func:`export_texture`, width Wt - 1)
            exactly; without it, the continuous ``((u + 1) / 2, 1 - (v + 1) / 2)``.

    Returns:
        verts_out (V2, 3) (the first V rows are ``verts``), faces_out (F, 3), uv
        (V2, 2) in the OBJ convention (v = 0 at the image bottom); u lies in
        [0, 1 + one face width] (seam faces reach past 1: the texture repeats).
    """
    n_verts = verts.shape[0]
    faces = faces.long()
    p = sphere.double() / sphere.double().norm(dim=-1, keepdim=True).clamp_min(1e-12)
    u = torch.atan2(p[:, 1], p[:, 0]) / math.pi  # (V,) in [-1, 1]
    v = 2 * torch.acos(p[:, 2].clamp(-1, 1)) / math.pi - 1  # -1 = +Z pole = top row
    pole = (p[:, 0] ** 2 + p[:, 1] ** 2) < 1e-12  # (V,) u undefined
    fu = u[faces].clone()  # (F, 3)
    fpole = pole[faces]  # (F, 3)
    # Seam: a face spanning more than half the circle in u wraps around u = +-1.
    lo = torch.where(fpole, math.inf, fu).min(1).values
    hi = torch.where(fpole, -math.inf, fu).max(1).values
    cross = (hi - lo) > 1.0  # (F,)
    fu = torch.where(cross[:, None] & (fu < 0) & ~fpole, fu + 2, fu)
    # Pole corners: the mean u of the face's non-pole corners.
    w = (~fpole).double()
    mean_u = (fu * w).sum(1) / w.sum(1).clamp_min(1)
    fu = torch.where(fpole, mean_u[:, None], fu)
    # One exported vertex per distinct (vertex, u); a vertex keeps its own slot for its
    # own u, or (a pole) for its first distinct u, so no slot is left unreferenced.
    vid = faces.reshape(-1)  # (3F,)
    cu = fu.reshape(-1)
    key = torch.round(cu * 1e6).long()
    own = key == torch.round(u[vid] * 1e6).long()
    uniq, inv = torch.unique(
        torch.stack([vid[~own], key[~own]], 1), dim=0, return_inverse=True
    )
    has_own = torch.zeros(n_verts, dtype=torch.bool)
    has_own[vid[own]] = True
    first = torch.ones(uniq.shape[0], dtype=torch.bool)
    first[1:] = uniq[1:, 0] != uniq[:-1, 0]
    reuse = first & ~has_own[uniq[:, 0]]
    slot = torch.empty(uniq.shape[0], dtype=torch.long)
    slot[reuse] = uniq[reuse, 0]
    n_new = int((~reuse).sum())
    slot[~reuse] = n_verts + torch.arange(n_new)
    new_faces = vid.clone()
    new_faces[~own] = slot[inv]
    uv_all = torch.cat([torch.stack([u, v], -1), torch.zeros(n_new, 2, dtype=u.dtype)])
    src = torch.cat([torch.arange(n_verts), uniq[~reuse, 0]])  # (V2,) source vertex
    uv_all[slot, 0] = uniq[:, 1].double() / 1e6
    uv_all[:, 1] = v[src]
    verts_out = verts[src]
    uu, vv = uv_all.unbind(-1)
    if texture_hw is None:
        s, t_down = (uu + 1) / 2, (vv + 1) / 2
    else:
        ht, wt = texture_hw
        # model column j (u = -1 + 2j / (Wt - 1)) -> centre of exported column j of
        # Wt - 1, i.e. s = (j + 0.5) / (Wt - 1); rows likewise with Ht rows.
        s = (uu + 1) / 2 + 0.5 / (wt - 1)
        t_down = ((vv + 1) / 2 * (ht - 1) + 0.5) / ht
    uv_tex = torch.stack([s, 1 - t_down], -1).to(
        verts.dtype if verts.is_floating_point() else torch.float32
    )
    return verts_out, new_faces.view(-1, 3), uv_tex


def export_texture(texture: torch.Tensor) -> Image.Image:
    """The texture image as exported: (3, Ht, Wt) -> RGB PIL image of Ht x (Wt - 1).

    The last column repeats the seam meridian of the first (u = +1 = u = -1), so it
    is dropped and the image tiles with period one width (module docstring).
    """
    a = texture[:, :, :-1].permute(1, 2, 0).clamp(0, 1).numpy()
    return Image.fromarray((a * 255 + 0.5).astype(np.uint8), mode="RGB")


_OBJ_HEADER = (
    "# MCMR reconstruction (y up; vt: v = 0 at the bottom of texture.png)",
    "mtllib mesh.mtl",
    "usemtl material0",
)


_MTL = """# MCMR reconstruction
newmtl material0
Ka 0.000000 0.000000 0.000000
Kd 1.000000 1.000000 1.000000
Ks 0.000000 0.000000 0.000000
Ns 1.000000
d 1.000000
illum 1
map_Kd texture.png
"""


def export(
    rec: Reconstruction, out_dir: str | os.PathLike, turntable_size: int = 256
) -> Path:
    """Write the mesh files, pose, weights and turntable of one reconstruction.

    The folder is written under a temporary name and swapped in when complete.

    Args:
        rec: the reconstruction.
        out_dir: the folder (replaced if it exists).
        turntable_size: side of each turntable view in pixels (0: no turntable).

    Returns:
        The folder.
    """
    import trimesh

    out_dir = Path(out_dir)
    if (out_dir.exists() or out_dir.is_symlink()) and not out_dir.is_dir():
        raise ReconstructError(f"{out_dir}: exists and is not a folder")
    with atomic_dir(out_dir) as tmp:
        verts, faces, uv = export_uv(
            rec.verts, rec.faces, rec.sphere_verts, tuple(rec.texture.shape[1:])
        )
        verts = verts * verts.new_tensor(EXPORT_AXES)  # y up (module docstring)
        v_np, f_np, uv_np = (
            verts.numpy().astype(np.float64),
            faces.numpy(),
            uv.numpy().astype(np.float64),
        )
        tex = export_texture(rec.texture)
        tex.save(tmp / "texture.png")
        material = trimesh.visual.material.PBRMaterial(
            name="material0",
            baseColorTexture=tex,
            baseColorFactor=[255, 255, 255, 255],
            metallicFactor=0.0,
            roughnessFactor=1.0,
        )
        visual = trimesh.visual.TextureVisuals(uv=uv_np, material=material)
        mesh = trimesh.Trimesh(v_np, f_np, visual=visual, process=False)
        (tmp / "mesh.glb").write_bytes(mesh.export(file_type="glb"))
        write_obj(tmp / "mesh.obj", v_np, f_np, uv_np, header=_OBJ_HEADER)
        (tmp / "mesh.mtl").write_text(_MTL)
        (tmp / "pose.json").write_text(json.dumps(rec.pose(), indent=2))
        (tmp / "meanshape_weights.json").write_text(
            json.dumps(
                {"weights": rec.weights, "argmax": int(np.argmax(rec.weights))},
                indent=2,
            )
        )
        if turntable_size > 0:
            views = render_turntable(
                rec.verts[None],
                rec.faces,
                turntable_size,
                texture=rec.texture[None],
                sphere_verts=rec.sphere_verts,
            )[0]  # (5, 3, H, W)
            strip = torch.cat(list(views), dim=2).permute(1, 2, 0).numpy()  # (H, 5W, 3)
            Image.fromarray((strip * 255 + 0.5).astype(np.uint8)).save(
                tmp / "turntable.png"
            )
    return out_dir


# ----------------------------------------------------------------------------- files


def expand_inputs(inputs: Iterable[str | os.PathLike]) -> list[Path]:
    """Files as given, folders expanded to their image files (sorted)."""
    out = []
    for x in inputs:
        p = Path(x)
        if p.is_dir():
            out += sorted(
                f
                for f in p.iterdir()
                if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES
            )
        else:
            out.append(p)
    return out


def _key(path: str | os.PathLike) -> str:
    return os.path.normcase(os.path.abspath(os.fspath(path)))


def reconstruct_files(
    model: MCMR,
    inputs: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    bboxes: dict[str, Sequence[float]] | None = None,
    masks: dict[str, str] | None = None,
    batch_size: int = 8,
    progress: bool = True,
    turntable_size: int = 256,
) -> tuple[list[Path], list[tuple[str, str]]]:
    """Reconstruct many files with batched inference; bad files are reported, not fatal.

    Args:
        model: trained model (on its device).
        inputs: files and folders.
        out_dir: one sub-folder per image (its stem; duplicates get a suffix).
        bboxes: file -> bbox; masks: file -> mask path (keys compared as absolute paths).
        batch_size: images per forward pass.
        progress: tqdm bar (stderr).
        turntable_size: side of each turntable view (0: no turntable).

    Returns:
        (written folders, [(file, error message)]).

    Raises:
        ReconstructError: no input at all, a bbox / mask for a file that is not among
            the inputs, or ``batch_size < 1``.
    """
    from tqdm import tqdm

    if batch_size < 1:
        raise ReconstructError(f"batch size must be >= 1, got {batch_size}")
    files = expand_inputs(inputs)
    failed: list[tuple[str, str]] = []
    for x in inputs:
        if Path(x).is_dir() and not any(f.parent == Path(x) for f in files):
            failed.append(
                (
                    str(x),
                    f"{x}: folder has no image files ({', '.join(sorted(IMAGE_SUFFIXES))})",
                )
            )
    if not files and not failed:
        raise ReconstructError("no input images")
    known = {_key(f) for f in files}
    bb = {_key(k): v for k, v in (bboxes or {}).items()}
    mm = {_key(k): v for k, v in (masks or {}).items()}
    for what, given in (("bbox", bboxes or {}), ("mask", masks or {})):
        unknown = [k for k in given if _key(k) not in known]
        if unknown:
            raise ReconstructError(
                f"--{what} given for {', '.join(map(str, unknown))}: not among the input images"
            )
    out_dir = Path(out_dir)
    done: list[Path] = []
    used: set[str] = set()
    size = model.config.image_size
    bar = tqdm(total=len(files), desc="reconstruct", unit="img", disable=not progress)
    for start in range(0, len(files), batch_size):
        chunk = files[start : start + batch_size]
        crops, boxes, ok, sizes = [], [], [], []
        for f in chunk:
            try:
                arr = _decode(f)
                bbox = _bbox_from(arr, bb.get(_key(f)), mm.get(_key(f)), str(f))
                crop, box = crop_image(arr, bbox, size, str(f))
                crops.append(crop)
                boxes.append(box)
                ok.append(f)
                sizes.append((arr.shape[1], arr.shape[0]))
            except ReconstructError as e:
                failed.append((str(f), str(e)))
        if crops:
            try:
                recs = reconstruct_batch(model, torch.stack(crops), boxes, ok, sizes)
            except ReconstructError:  # find the culprit(s) one by one
                recs = []
                for i, f in enumerate(ok):
                    try:
                        recs += reconstruct_batch(
                            model, crops[i][None], [boxes[i]], [f], [sizes[i]]
                        )
                    except ReconstructError as e:
                        failed.append((str(f), str(e)))
                        recs.append(None)
            for f, rec in zip(ok, recs):
                if rec is None:
                    continue
                sub, k = f.stem, 1
                while sub in used:
                    k += 1
                    sub = f"{f.stem}_{k}"
                used.add(sub)
                try:
                    done.append(export(rec, out_dir / sub, turntable_size))
                except (OSError, ValueError) as e:
                    failed.append(
                        (str(f), f"{f}: could not write {out_dir / sub} ({e})")
                    )
        bar.update(len(chunk))
    bar.close()
    return done, failed
