"""Training / evaluation dataset over a preprocessed folder (``<folder>/<split>/``).

Reads the memory-mapped ``images.npy`` / ``masks.npy`` written by
:func:`pipeline.data.preprocess.preprocess`; never decodes images.

Train-time augmentation (``augment=True``), deterministic per (seed, epoch, index):

- **jitter**: a random similarity of the crop, the new crop being the square of
  centre ``c`` and half-side ``sigma`` in the old crop's normalised coordinates, with
  ``sigma ~ U[1 - j, 1 + j]`` and ``c ~ U[-j, j]^2 * 2`` (a shift of up to ``j`` times
  the side; ``j = jitter_factor``). An output pixel at ``p'`` samples the old crop at
  ``p = c + sigma p'`` (``F.affine_grid`` / ``F.grid_sample`` with
  ``align_corners=False``, which is exactly our pixel-centre convention; bilinear
  image, nearest mask, zeros outside the stored crop). Weak perspective commutes with
  image-plane similarities, so the camera update is exact:
  ``s' = s / sigma``, ``t' = (t - c) / sigma``.
- **flip**: with probability ``flip_probability`` the image and mask are mirrored
  and the camera goes through :func:`pipeline.geometry.flip_camera` (exact with our
  pixel centres).

The official code jitters the box before cropping (so the margin shows real image
content); ours jitters the stored crop, whose margin is the preprocessing padding.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F

from pipeline.data.errors import DataError
from pipeline.data.manifest import read_manifest
from pipeline.data.schema import CROP_COLUMNS, SOURCE_COLUMNS, SPLITS
from pipeline.geometry.camera import flip_camera

CAMERA_COLUMNS = ("s", "tx", "ty", "qw", "qx", "qy", "qz")


def load_manifest(folder: str | os.PathLike, split: str) -> pd.DataFrame:
    """The manifest of a preprocessed split (source + crop columns).

    Raises:
        DataError: missing / unreadable manifest or a missing column.
    """
    return read_manifest(
        Path(folder) / split / "manifest.parquet", SOURCE_COLUMNS + CROP_COLUMNS
    )


def class_names(folder: str | os.PathLike) -> list[str]:
    """Sorted categories present in any split of a preprocessed folder."""
    folder = Path(folder)
    cats: set[str] = set()
    found = False
    for sp in SPLITS:
        if (folder / sp / "manifest.parquet").is_file():
            found = True
            cats |= set(load_manifest(folder, sp)["category"].astype(str))
    if not found:
        raise DataError(
            folder, None, None, "no preprocessed split found", reason="missing_file"
        )
    return sorted(cats)


def jitter_crop(
    image: torch.Tensor, mask: torch.Tensor, cam: torch.Tensor, sigma: float, center
):
    """Resample a crop under a similarity and update the camera exactly.

    Args:
        image: (3, R, R) float.
        mask: (1, R, R) float.
        cam: (7,) float [s, tx, ty, qw, qx, qy, qz].
        sigma: half-side of the new crop in old normalised units (1 = unchanged).
        center: (cx, cy) centre of the new crop in old normalised units.

    Returns:
        (image, mask, cam) of the new crop.
    """
    cx, cy = float(center[0]), float(center[1])
    theta = torch.tensor([[[sigma, 0.0, cx], [0.0, sigma, cy]]], dtype=image.dtype)
    grid = F.affine_grid(
        theta, [1, 1, image.shape[-2], image.shape[-1]], align_corners=False
    )
    img = F.grid_sample(
        image[None], grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )[0]
    msk = F.grid_sample(
        mask[None], grid, mode="nearest", padding_mode="zeros", align_corners=False
    )[0]
    cam = cam.clone()
    cam[0] = cam[0] / sigma
    cam[1] = (cam[1] - cx) / sigma
    cam[2] = (cam[2] - cy) / sigma
    return img, msk, cam


def flip_crop(image: torch.Tensor, mask: torch.Tensor, cam: torch.Tensor):
    """Mirror a crop horizontally with :func:`pipeline.geometry.flip_camera`."""
    s, t, q = flip_camera(cam[None, :1], cam[None, 1:3], cam[None, 3:])
    return image.flip(-1), mask.flip(-1), torch.cat([s[0], t[0], q[0]])


class CropDataset(torch.utils.data.Dataset):
    """Preprocessed crops of one split as a torch ``Dataset``.

    Args:
        folder: the preprocessed folder (``<folder>/<split>/{images,masks}.npy`` ...).
        split: ``train``, ``val`` or ``test``.
        classes: category order of the ``category`` index; rows of other categories
            are left out; None = :func:`class_names` of the folder.
        augment: apply jitter and flip (training).
        jitter_factor: see the module docstring (0 = no jitter).
        flip_probability: probability of a horizontal flip.
        seed: augmentation seed; with :meth:`set_epoch` an item is a pure function of
            (seed, epoch, index).

    Items: ``image`` (3, R, R) float [0, 1], ``mask`` (1, R, R) float {0, 1}, ``cam``
    (7,) float [s, tx, ty, qw, qx, qy, qz], ``category`` long (index into ``classes``),
    ``subcategory`` long, ``index`` long (row of the split manifest).
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        split: str,
        classes: Sequence[str] | None = None,
        augment: bool = False,
        jitter_factor: float = 0.05,
        flip_probability: float = 0.5,
        seed: int = 0,
    ) -> None:
        self.folder = Path(folder)
        self.split = split
        self.dir = self.folder / split
        self.manifest = load_manifest(self.folder, split)
        present = class_names(self.folder)
        if classes is None:
            self.classes = present
        else:
            self.classes = list(classes)
            for c in self.classes:
                if c not in present:
                    raise DataError(
                        self.folder,
                        None,
                        "classes",
                        f"unknown class name {c!r} (present: {present})",
                        reason="unknown_class",
                    )
        cats = self.manifest["category"].astype(str).to_numpy()
        self.rows = np.flatnonzero(np.isin(cats, self.classes))
        index = {c: i for i, c in enumerate(self.classes)}
        self.category = np.array([index.get(c, -1) for c in cats], dtype=np.int64)
        self.subcategory = self.manifest["subcategory"].to_numpy(np.int64)
        self.cams = self.manifest[list(CAMERA_COLUMNS)].to_numpy(np.float32)
        self.augment = augment
        self.jitter_factor = float(jitter_factor)
        self.flip_probability = float(flip_probability)
        self.seed = int(seed)
        self.epoch = 0
        self._images = self._masks = None
        images, masks = self._arrays()
        n = len(self.manifest)
        for name, arr, ch in (("images.npy", images, 3), ("masks.npy", masks, 1)):
            if (
                arr.ndim != 4
                or arr.shape[0] != n
                or arr.shape[1] != ch
                or arr.shape[2] != arr.shape[3]
            ):
                raise DataError(
                    self.dir / name,
                    None,
                    None,
                    f"shape {arr.shape} does not match {n} manifest rows "
                    f"of ({ch}, R, R) crops",
                    reason="bad_array",
                )
        if images.shape[2:] != masks.shape[2:]:
            raise DataError(
                self.dir / "masks.npy",
                None,
                None,
                "image and mask sizes differ",
                reason="bad_array",
            )
        self.image_size = int(images.shape[-1])

    def _arrays(self):
        if self._images is None:  # opened lazily, so workers map their own copy
            for name in ("images.npy", "masks.npy"):
                if not (self.dir / name).is_file():
                    raise DataError(
                        self.dir / name,
                        None,
                        None,
                        "missing packed array",
                        reason="missing_file",
                    )
            try:
                self._images = np.load(self.dir / "images.npy", mmap_mode="r")
                self._masks = np.load(self.dir / "masks.npy", mmap_mode="r")
            except (OSError, ValueError) as e:
                raise DataError(
                    self.dir,
                    None,
                    None,
                    f"unreadable packed array ({e})",
                    reason="bad_array",
                ) from None
        return self._images, self._masks

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_images"] = state["_masks"] = None
        return state

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draw of an epoch."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        row = int(self.rows[i])
        images, masks = self._arrays()
        image = torch.from_numpy(np.array(images[row])).float().div_(255.0)
        mask = torch.from_numpy(np.array(masks[row])).float()
        cam = torch.from_numpy(self.cams[row].copy())
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, row])
            j = self.jitter_factor
            sigma = 1.0 + rng.uniform(-j, j)
            center = rng.uniform(-j, j, size=2) * 2.0
            flip = rng.random() < self.flip_probability
            if j > 0:
                image, mask, cam = jitter_crop(image, mask, cam, sigma, center)
            if flip:
                image, mask, cam = flip_crop(image, mask, cam)
        return {
            "image": image,
            "mask": mask,
            "cam": cam,
            "category": torch.tensor(self.category[row], dtype=torch.long),
            "subcategory": torch.tensor(self.subcategory[row], dtype=torch.long),
            "index": torch.tensor(row, dtype=torch.long),
        }
