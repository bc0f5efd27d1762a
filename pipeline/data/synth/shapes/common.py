"""What the shape families share: sub-type names, jittered draws, profiles, tubes.

The ``_`` names are private to the builders of this package (``shapes/*.py``).
"""

from __future__ import annotations

import numpy as np

from pipeline.data.schema import P3D_SUBTYPES
from pipeline.data.synth.parts import Part, cylinder

P3D_SUBTYPE_NAMES: dict[str, tuple[str, ...]] = {
    "aeroplane": ("airliner", "jumbo", "fighter", "light-prop", "biplane", "glider",
                  "business-jet", "transport"),
    "bicycle": ("road", "mountain", "bmx", "city", "tandem", "cruiser"),
    "boat": ("sailboat", "motorboat", "rowboat", "ferry", "canoe", "catamaran"),
    "bottle": ("wine", "beer", "water", "soda", "jug", "flask", "squat", "liquor"),
    "bus": ("city", "double-decker", "coach", "school", "minibus", "articulated"),
    "car": ("sedan", "hatchback", "suv", "pickup", "van", "coupe", "wagon", "minivan",
            "sports", "jeep"),
    "chair": ("dining", "armchair", "office", "bar-stool", "folding", "rocking", "lounge",
              "high-chair", "stacking", "wingback"),
    "diningtable": ("rectangular", "round-pedestal", "square", "trestle", "glass-top",
                    "oval"),
    "motorbike": ("sport", "cruiser", "dirt", "scooter", "touring"),
    "sofa": ("three-seat", "loveseat", "club", "chesterfield", "armless", "double-chaise"),
    "train": ("diesel", "high-speed", "steam", "tram"),
    "tvmonitor": ("flat-tv", "crt", "desktop-monitor", "wall-panel"),
}  # fmt: skip

assert all(len(P3D_SUBTYPE_NAMES[c]) == n for c, n in P3D_SUBTYPES.items())


class _R:
    """Uniform draws around sub-type means."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def j(self, x: float, rel: float = 0.12) -> float:
        """``x`` jittered by up to +-``rel`` relative."""
        return x * float(self.rng.uniform(1 - rel, 1 + rel))


# ------------------------------------------------------------------------- profiles
def _chamfer_rect(c: float = 0.25) -> np.ndarray:
    """Convex chamfered square over u in [-1, 1], v in [-0.5, 0.5] (8 points)."""
    cv = 0.5 * c
    return np.array([
        (1, -0.5 + cv), (1, 0.5 - cv), (1 - c, 0.5), (-1 + c, 0.5),
        (-1, 0.5 - cv), (-1, -0.5 + cv), (-1 + c, -0.5), (1 - c, -0.5),
    ], dtype=np.float64)  # fmt: skip


def _circle(n: int = 12) -> np.ndarray:
    t = 2 * np.pi * (np.arange(n) + 0.5) / n
    return np.stack([np.cos(t), np.sin(t)], 1)


def _trapezoid(top: float = 0.8) -> np.ndarray:
    """Cabin cross-section: v from 0 (bottom, width 2) to 1 (top, width 2*top)."""
    return np.array([(1, 0), (top, 1), (-top, 1), (-1, 0)], dtype=np.float64)


def _st(z, su, sv, ov, ou=0.0):
    return (z, su, sv, ou, ov)


def _tube(p0, p1, r, slot, sections=8) -> Part:
    return cylinder(p0, p1, r, slot, sections=sections)
