"""Wavefront OBJ: one writer (plain or textured) and one reader, for triangle meshes.

Used for the meanshape artifacts of training (:func:`write_obj`, read back by the
figures with :func:`read_obj`) and for the textured reconstruction export
(``uv`` plus a material library). Coordinates are written with six decimals, faces
1-based; a textured face reads ``f a/a b/b c/c`` (vertex i has texture vertex i).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

__all__ = ["obj_text", "read_obj", "write_obj"]


def _rows(a: Any) -> list:
    """Nested Python lists of a tensor (any device) or numpy array."""
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu()
    return a.tolist()


def obj_text(
    verts: Any,
    faces: Any,
    uv: Any | None = None,
    *,
    header: Sequence[str] = (),
) -> str:
    """The OBJ text of a triangle mesh.

    Args:
        verts: (V, 3) float, tensor or numpy array.
        faces: (F, 3) int, 0-based vertex indices.
        uv: (V, 2) float texture coordinates (one per vertex), or None.
        header: lines written first, as given (comments, ``mtllib``, ``usemtl``).

    Returns:
        The file's text: the header, ``v`` lines, ``vt`` lines (with ``uv``), then
        ``f`` lines, each ending in a newline.
    """
    lines = list(header)
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in _rows(verts)]
    face = "f {0} {1} {2}"
    if uv is not None:
        lines += [f"vt {a:.6f} {b:.6f}" for a, b in _rows(uv)]
        face = "f {0}/{0} {1}/{1} {2}/{2}"
    lines += [face.format(a + 1, b + 1, c + 1) for a, b, c in _rows(faces)]
    return "\n".join(lines) + "\n"


def write_obj(
    path: Path,
    verts: Any,
    faces: Any,
    uv: Any | None = None,
    *,
    header: Sequence[str] = (),
) -> Path:
    """Write :func:`obj_text` to ``path``.

    Args:
        path: destination (written in place: callers that need atomicity write
            inside an atomic folder).
        verts: (V, 3) float.
        faces: (F, 3) int, 0-based.
        uv: (V, 2) float, or None.
        header: lines written first.

    Returns:
        ``path``.
    """
    path.write_text(obj_text(verts, faces, uv, header=header))
    return path


def read_obj(path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertices and faces of a triangle OBJ (plain or textured ``f a/t ...``).

    Args:
        path: the file.

    Returns:
        verts: (V, 3) float32.
        faces: (F, 3) long, 0-based (texture indices dropped).
    """
    v, f = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            f.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return torch.tensor(v, dtype=torch.float32), torch.tensor(f, dtype=torch.long)
