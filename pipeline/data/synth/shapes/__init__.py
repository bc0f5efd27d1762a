"""Procedural mesh families of the 12 Pascal3D+ categories, built from parts.

Each category has as many sub-types as ``schema.P3D_SUBTYPES`` (the Pascal3D+ CAD
count); a sub-type fixes the list of parts (so its topology is fixed, see
:mod:`pipeline.data.synth.parts`) and the means of its proportions, and every instance
draws its proportions around those means (roughly +-10-20 %). One module per family:
``vehicles`` (car, bus, train), ``two_wheelers`` (bicycle, motorbike),
``aircraft_boats`` (aeroplane, boat), ``furniture`` (chair, diningtable, sofa) and
``objects`` (bottle, tvmonitor); ``common`` holds the sub-type names and what the
builders share.

Builders work in a y-UP frame (ground at y = 0, front toward -z, symmetric about
x = 0); :func:`build_p3d` turns the result into the canonical y-DOWN frame with a
half turn about z (a rotation, so faces stay outward; the shapes are mirror
symmetric in x, so the half turn equals flipping y) and normalises it.
"""

from __future__ import annotations

import numpy as np

from pipeline.data.schema import P3D_SUBTYPES
from pipeline.data.synth.parts import Y_DOWN, Part, normalise_parts
from pipeline.data.synth.shapes import (
    aircraft_boats,
    furniture,
    objects,
    two_wheelers,
    vehicles,
)
from pipeline.data.synth.shapes.common import _R, P3D_SUBTYPE_NAMES

__all__ = ["P3D_SUBTYPE_NAMES", "build_p3d"]

_BUILDERS = {
    **vehicles.BUILDERS,
    **two_wheelers.BUILDERS,
    **aircraft_boats.BUILDERS,
    **furniture.BUILDERS,
    **objects.BUILDERS,
}


def build_p3d(category: str, subtype: int, rng: np.random.Generator) -> list[Part]:
    """Parts of one random instance of a Pascal-like category and sub-type.

    Args:
        category: one of ``schema.P3D_CLASSES``.
        subtype: 0 .. ``P3D_SUBTYPES[category] - 1``.
        rng: the instance's generator (proportions only; the topology is fixed).

    Returns:
        Closed parts in the canonical frame (y down, front -z, symmetric in x),
        normalised: bbox centred, largest side 0.9.

    Raises:
        KeyError, ValueError: unknown category or sub-type out of range.
    """
    if category not in _BUILDERS:
        raise KeyError(f"unknown category {category!r}; known: {sorted(_BUILDERS)}")
    if not 0 <= subtype < P3D_SUBTYPES[category]:
        raise ValueError(
            f"{category}: subtype must be in [0, {P3D_SUBTYPES[category]}), got {subtype}"
        )
    parts = _BUILDERS[category](subtype, _R(rng))
    return normalise_parts([p.moved(Y_DOWN) for p in parts])
