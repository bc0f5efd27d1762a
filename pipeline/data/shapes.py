"""The ground-truth meshes of a preprocessed split, packed in one file: ``shapes.npz``.

A source collection keeps a mesh per shape id (``shapes/<shape_id>.npz``, schema.py);
preprocessing packs those its split's objects name into the split's ``shapes.npz``,
which evaluation reads, so that an evaluation depends on its preprocessed split alone
and not on the whole source collection (images and segmenter outputs included):

- ``ids`` (K,) str, sorted, unique;
- ``verts`` (sum V_k, 3) float32 and ``verts_offsets`` (K + 1,) int64: mesh k's vertices
  are ``verts[verts_offsets[k]:verts_offsets[k + 1]]``;
- ``faces`` (sum F_k, 3) int64 and ``faces_offsets`` (K + 1,) int64, the same way, each
  mesh's faces indexing its own vertices.

A split without ground-truth shapes (real CUB, or no object with a ``shape_id``) has
K = 0.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from pipeline.atomic import write_npz
from pipeline.data.errors import DataError

# what np.load raises for a file that is not a readable .npz: a truncated or corrupt
# zip BadZipFile or EOFError, a pickled array ValueError, a missing member KeyError
_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)

SHAPES_FILE = "shapes.npz"


def pack_shapes(
    collection_dir: str | os.PathLike, shape_ids: Iterable[str], out: str | os.PathLike
) -> int:
    """Pack the collection's meshes of ``shape_ids`` into ``out`` (a ``shapes.npz``).

    Args:
        collection_dir: the source collection (``shapes/<id>.npz``: ``verts`` (V, 3),
            ``faces`` (F, 3)).
        shape_ids: the ids to pack; empty strings (no ground truth) are left out.
        out: the file to write (in place: inside the split's temporary folder), with
            a fixed member timestamp, so the same input gives the same bytes.

    Returns:
        K, the number of meshes written.

    Raises:
        DataError: a mesh file is missing, unreadable or of the wrong shape (the file
            and field are named).
    """
    ids = sorted({s for s in shape_ids if isinstance(s, str) and s})
    verts, faces = [], []
    for sid in ids:
        path = Path(collection_dir) / "shapes" / f"{sid}.npz"
        if not path.is_file():
            raise DataError(
                path,
                sid,
                "shape_id",
                "ground-truth shape missing",
                reason="missing_file",
            )
        try:
            with np.load(path) as z:
                v, f = np.asarray(z["verts"], np.float32), np.asarray(z["faces"])
        except _UNREADABLE as e:
            raise DataError(path, sid, "verts/faces", f"unreadable: {e}") from None
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise DataError(
                path,
                sid,
                "verts/faces",
                f"expected (V, 3) and (F, 3), got {v.shape}, {f.shape}",
            )
        verts.append(v)
        faces.append(f.astype(np.int64))
    write_npz(
        out,
        ids=np.array(ids, dtype=str),
        verts=np.concatenate(verts) if verts else np.zeros((0, 3), np.float32),
        verts_offsets=np.cumsum([0, *map(len, verts)]).astype(np.int64),
        faces=np.concatenate(faces) if faces else np.zeros((0, 3), np.int64),
        faces_offsets=np.cumsum([0, *map(len, faces)]).astype(np.int64),
    )
    return len(ids)


def load_shapes(
    split_dir: str | os.PathLike, shape_ids: Iterable[str]
) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """The ground-truth meshes of ``shape_ids`` from a split's ``shapes.npz``.

    Args:
        split_dir: a preprocessed split (``<out>/<split>/``).
        shape_ids: ids to load (empty strings are skipped).

    Returns:
        id -> (verts (V, 3) float32, faces (F, 3) long).

    Raises:
        DataError: no ``shapes.npz`` (a split preprocessed before it was written:
            rerun preprocess), an unreadable one, or an id it does not hold.
    """
    path = Path(split_dir) / SHAPES_FILE
    if not path.is_file():
        raise DataError(
            path,
            None,
            None,
            "no packed ground-truth shapes; rerun preprocess",
            reason="missing_file",
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            ids, verts, faces = z["ids"].tolist(), z["verts"], z["faces"]
            vo, fo = z["verts_offsets"], z["faces_offsets"]
    except _UNREADABLE as e:
        raise DataError(path, None, "ids/verts/faces", f"unreadable: {e}") from None
    index = {sid: k for k, sid in enumerate(ids)}
    out = {}
    for sid in sorted({s for s in shape_ids if isinstance(s, str) and s}):
        if sid not in index:
            raise DataError(path, sid, "ids", "ground-truth shape missing")
        k = index[sid]
        out[sid] = (
            torch.from_numpy(verts[vo[k] : vo[k + 1]].copy()).float(),
            torch.from_numpy(faces[fo[k] : fo[k + 1]].copy()).long(),
        )
    return out
