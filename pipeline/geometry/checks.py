"""Shape checks shared by every public entry point (kornia style)."""

from __future__ import annotations

import torch


def check_shape(x: torch.Tensor, spec: str, name: str = "tensor") -> None:
    """Raise ``ValueError`` unless ``x`` matches ``spec``.

    Args:
        x: the tensor to check.
        spec: space separated dimensions; an integer is an exact size, a letter
            any size, ``*`` any number of leading dims, e.g. ``"N V 3"``.
        name: the argument name used in the message.

    Raises:
        ValueError: naming the expected and the actual shape.
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    dims = spec.split()
    shape = tuple(x.shape)
    if dims and dims[0] == "*":
        dims = dims[1:]
        ok = len(shape) >= len(dims)
        shape_tail = shape[len(shape) - len(dims) :] if ok else shape
    else:
        ok = len(shape) == len(dims)
        shape_tail = shape
    if ok:
        for d, n in zip(dims, shape_tail):
            if d.isdigit() and int(d) != n:
                ok = False
                break
    if not ok:
        raise ValueError(f"{name}: expected shape ({spec}), got {list(shape)}")
