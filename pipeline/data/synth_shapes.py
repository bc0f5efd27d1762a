"""Procedural mesh families of the 12 Pascal3D+ categories, built from parts.

Each category has as many sub-types as ``schema.P3D_SUBTYPES`` (the Pascal3D+ CAD
count); a sub-type fixes the list of parts (so its topology is fixed, see
``synth_parts``) and the means of its proportions, and every instance draws its
proportions around those means (roughly +-10-20 %).

Builders work in a y-UP frame (ground at y = 0, front toward -z, symmetric about
x = 0); :func:`build_p3d` turns the result into the canonical y-DOWN frame with a
half turn about z (a rotation, so faces stay outward; the shapes are mirror
symmetric in x, so the half turn equals flipping y) and normalises it.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.data.schema import P3D_SUBTYPES
from pipeline.data.synth_parts import (
    Part,
    box,
    cylinder,
    ellipsoid,
    extrude,
    lathe,
    loft,
    normalise_parts,
    pair_x,
    rot_x,
    rot_y,
    rot_z,
    torus,
)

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

Y_DOWN = rot_z(math.pi)  # y-up builder frame -> canonical y-down frame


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


# --------------------------------------------------------------------------- helpers
def _wheel_pair(
    x: float,
    y: float,
    z: float,
    r: float,
    width: float,
    hub: float = 0.55,
    tyre: str = "tyre",
    hub_slot: str = "hub",
    n_major: int = 18,
) -> list[Part]:
    """Two tyres (tori about x) with hub discs at (+-x, y, z)."""
    minor = r * 0.5 * (1 - hub) + 1e-3
    t = torus(
        (x, y, z),
        r - minor,
        minor,
        tyre,
        "x",
        n_major=n_major,
        n_minor=6,
        minor_scale=(1.0, 0.5 * width / minor),
    )
    h = cylinder(
        (x - 0.42 * width, y, z),
        (x + 0.42 * width, y, z),
        r * hub + minor * 0.2,
        hub_slot,
        sections=12,
    )
    return pair_x(t) + pair_x(h)


def _wheel_center(
    y: float,
    z: float,
    r: float,
    width: float,
    hub: float = 0.5,
    tyre: str = "tyre",
    hub_slot: str = "hub",
) -> list[Part]:
    """One wheel centred at x = 0 (bicycles, motorbikes)."""
    minor = r * 0.5 * (1 - hub) + 1e-3
    t = torus(
        (0, y, z),
        r - minor,
        minor,
        tyre,
        "x",
        n_major=24,
        n_minor=6,
        minor_scale=(1.0, 0.5 * width / minor),
    )
    h = cylinder(
        (-0.3 * width, y, z),
        (0.3 * width, y, z),
        r * (1 - hub) * 0.9,
        hub_slot,
        sections=10,
    )
    return [t, h]


def _tube(p0, p1, r, slot, sections=8) -> Part:
    return cylinder(p0, p1, r, slot, sections=sections)


# ------------------------------------------------------------------------------ car
_CAR = {
    # L, W, body h, clearance, wheel r, cabin h, cabin start/roof start/roof end/end (0..1 of L),
    # rear height fraction at the end station, nose drop
    "sedan": (4.6, 1.80, 0.68, 0.16, 0.32, 0.44, 0.27, 0.42, 0.66, 0.84, 0.05, 0.30),
    "hatchback": (3.9, 1.72, 0.66, 0.16, 0.30, 0.50, 0.26, 0.44, 0.86, 0.96, 0.75, 0.30),
    "suv": (4.7, 1.90, 0.85, 0.26, 0.38, 0.62, 0.24, 0.38, 0.90, 0.97, 0.85, 0.22),
    "pickup": (5.3, 1.95, 0.80, 0.28, 0.38, 0.62, 0.28, 0.36, 0.52, 0.55, 0.95, 0.20),
    "van": (5.0, 1.95, 0.95, 0.20, 0.34, 0.95, 0.10, 0.24, 0.97, 0.99, 0.97, 0.10),
    "coupe": (4.5, 1.82, 0.60, 0.14, 0.32, 0.38, 0.32, 0.46, 0.62, 0.86, 0.04, 0.35),
    "wagon": (4.8, 1.80, 0.68, 0.16, 0.32, 0.48, 0.26, 0.42, 0.92, 0.97, 0.80, 0.30),
    "minivan": (5.0, 1.92, 0.78, 0.18, 0.34, 0.74, 0.14, 0.36, 0.92, 0.98, 0.85, 0.35),
    "sports": (4.4, 1.95, 0.50, 0.11, 0.33, 0.32, 0.34, 0.48, 0.58, 0.88, 0.03, 0.45),
    "jeep": (4.0, 1.80, 0.85, 0.36, 0.40, 0.70, 0.34, 0.38, 0.90, 0.92, 0.95, 0.10),
}  # fmt: skip


def _car(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["car"][subtype]
    L, W, hb, gc, rw, hc, c0, c1, c2, c3, rear_h, nose = _CAR[name]
    L, W, hb, gc, rw, hc = (
        r.j(L),
        r.j(W, 0.06),
        r.j(hb),
        r.j(gc + 0.05, 0.2),
        r.j(rw + 0.02, 0.08),
        r.j(hc),
    )
    c0, c1, c2, c3 = (c + r(-0.02, 0.02) for c in (c0, c1, c2, c3))
    zf = -L / 2
    prof = _chamfer_rect(0.22)
    mid = gc + hb / 2
    body = loft(
        prof,
        [
            _st(zf, 0.90 * W / 2, (1 - nose) * hb, mid - nose * hb / 2 * 0.6),
            _st(
                zf + 0.05 * L,
                0.98 * W / 2,
                (1 - 0.5 * nose) * hb,
                mid - nose * hb / 4 * 0.6,
            ),
            _st(zf + 0.20 * L, W / 2, hb, mid),
            _st(zf + 0.88 * L, W / 2, hb, mid),
            _st(zf + 0.97 * L, 0.97 * W / 2, 0.92 * hb, mid + 0.03 * hb),
            _st(-zf, 0.90 * W / 2, 0.78 * hb, mid + 0.06 * hb),
        ],
        "body",
    )
    belt = gc + hb - 0.02
    cw = 0.92 * W / 2
    cab = loft(
        _trapezoid(0.78),
        [
            _st(zf + c0 * L, cw, 0.02 * hc, belt),
            _st(zf + c1 * L, 0.97 * cw, hc, belt),
            _st(zf + c2 * L, 0.97 * cw, hc, belt),
            _st(zf + c3 * L, cw, max(rear_h, 0.02) * hc, belt),
        ],
        "window",
    )
    roof_len = (c2 - c1) * L
    roof = box(
        (0, belt + hc + 0.015, zf + 0.5 * (c1 + c2) * L),
        (2 * 0.97 * cw * 0.78 + 0.04, 0.05, roof_len + 0.06),
        "body",
    )
    parts = [body, cab, roof]
    if name == "van":  # cargo area: body-coloured upper box behind the front glass
        zc = zf + 0.40 * L
        parts.append(
            box(
                (0, belt + hc / 2, 0.5 * (zc + zf + 0.985 * L)),
                (2 * cw * 0.92, hc * 0.98, zf + 0.985 * L - zc),
                "body",
            )
        )
    if name == "pickup":  # dark bed floor and side walls
        zb0, zb1 = zf + 0.57 * L, zf + 0.99 * L
        parts.append(
            box(
                (0, belt + 0.012, 0.5 * (zb0 + zb1)),
                (0.86 * W, 0.03, zb1 - zb0),
                "trim",
            )
        )
        parts += pair_x(
            box(
                (0.46 * W, belt + 0.12, 0.5 * (zb0 + zb1)),
                (0.06 * W, 0.26, zb1 - zb0),
                "body",
            )
        )
        parts.append(box((0, belt + 0.12, zb1 - 0.02), (0.98 * W, 0.26, 0.05), "body"))
    if name == "jeep":  # spare wheel on the back
        parts.append(
            torus(
                (0, gc + 0.55 * hb, -zf + 0.08),
                rw * 0.7,
                rw * 0.3,
                "tyre",
                "z",
                n_major=16,
                n_minor=6,
            )
        )
    if name == "suv":  # roof rails
        parts += pair_x(
            box(
                (0.75 * cw, belt + hc + 0.06, zf + 0.5 * (c1 + c2) * L),
                (0.05, 0.05, roof_len),
                "trim",
            )
        )
    # lights, bumpers, grille
    yl = gc + (0.72 - 0.25 * nose) * hb
    parts += pair_x(
        box((0.33 * W, yl, zf + 0.01), (0.26 * W, 0.09 * hb + 0.05, 0.06), "light")
    )
    parts += pair_x(
        box(
            (0.36 * W, gc + 0.72 * hb, -zf - 0.01),
            (0.2 * W, 0.08 * hb + 0.05, 0.06),
            "taillight",
        )
    )
    parts.append(box((0, gc + 0.14, zf + 0.02), (0.96 * W, 0.14, 0.12), "trim"))
    parts.append(box((0, gc + 0.14, -zf - 0.02), (0.96 * W, 0.14, 0.12), "trim"))
    parts.append(
        box((0, yl - 0.03, zf + 0.005), (0.3 * W, 0.1 * hb + 0.04, 0.04), "trim")
    )
    wb = r.j(0.62 if name not in ("jeep", "van") else 0.68, 0.05) * L
    zmid = zf + 0.5 * L + (0.01 if name == "pickup" else 0.0) * L
    tw = r.j(0.11 * W, 0.1)
    for za in (zmid - wb / 2, zmid + wb / 2):
        parts += _wheel_pair(W / 2 - 0.5 * tw + 0.03, rw, za, rw, tw)
    return parts


# ------------------------------------------------------------------------------ bus
def _bus(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["bus"][subtype]
    L = r.j(
        {
            "city": 12,
            "double-decker": 10.5,
            "coach": 12.5,
            "school": 10.5,
            "minibus": 7.0,
            "articulated": 17.5,
        }[name],
        0.08,
    )
    W = r.j(2.5, 0.04)
    H = r.j({"double-decker": 4.2, "coach": 3.5, "minibus": 2.6}.get(name, 3.0), 0.06)
    gc, rw = r.j(0.35, 0.15), r.j(0.5 if name != "minibus" else 0.38, 0.06)
    zf = -L / 2
    parts: list[Part] = []
    prof = _chamfer_rect(0.12)
    hood = 1.6 if name == "school" else 0.0
    segs = [(zf + hood, -zf)]
    if name == "articulated":
        zj = zf + 0.57 * L
        segs = [(zf, zj - 0.6), (zj + 0.6, -zf)]
        parts.append(box((0, gc + H / 2, zj), (0.92 * W, 0.9 * H, 1.4), "trim"))
    for i, (za, zb) in enumerate(segs):
        ln = zb - za
        round_f = 0.98 if name in ("coach", "minibus") else 1.0
        parts.append(
            loft(
                prof,
                [
                    _st(za, 0.96 * W / 2 * round_f, 0.96 * H, gc + H / 2),
                    _st(za + 0.03 * ln, W / 2, H, gc + H / 2),
                    _st(zb - 0.02 * ln, W / 2, H, gc + H / 2),
                    _st(zb, 0.97 * W / 2, 0.97 * H, gc + H / 2),
                ],
                "body",
            )
        )
        bands = (
            [(0.52, 0.86)] if name != "double-decker" else [(0.26, 0.44), (0.66, 0.9)]
        )
        if name == "coach":
            bands = [(0.5, 0.9)]
        for b0, b1 in bands:
            y0, y1 = gc + b0 * H, gc + b1 * H
            z0 = za + (0.18 if (i == 0 and name != "school") else 0.06) * ln
            parts.append(
                box(
                    (0, 0.5 * (y0 + y1), 0.5 * (z0 + zb - 0.05 * ln)),
                    (W + 0.04, y1 - y0, zb - 0.05 * ln - z0),
                    "window",
                )
            )
    z_front = zf + hood
    # windscreen and front details
    parts.append(
        box(
            (
                0,
                gc + 0.68 * H if name != "double-decker" else gc + 0.35 * H,
                z_front - 0.01,
            ),
            (0.88 * W, 0.42 * H if name != "double-decker" else 0.3 * H, 0.06),
            "window",
        )
    )
    parts.append(
        box((0, gc + 0.93 * H, z_front - 0.02), (0.7 * W, 0.07 * H, 0.06), "light")
    )
    parts += pair_x(
        box(
            (0.36 * W, gc + 0.2 * H, z_front - 0.02),
            (0.18 * W, 0.08 * H, 0.06),
            "light",
        )
    )
    parts += pair_x(
        box(
            (0.38 * W, gc + 0.25 * H, -zf + 0.01),
            (0.14 * W, 0.1 * H, 0.05),
            "taillight",
        )
    )
    if name == "school":
        parts.append(
            loft(
                prof,
                [
                    _st(zf, 0.7 * W / 2, 0.32 * H, gc + 0.2 * H),
                    _st(zf + 0.15, 0.8 * W / 2, 0.38 * H, gc + 0.22 * H),
                    _st(zf + hood + 0.1, 0.85 * W / 2, 0.42 * H, gc + 0.22 * H),
                ],
                "body",
            )
        )
        parts.append(
            box((0, gc + 0.2 * H, zf + 0.02), (0.6 * W, 0.18 * H, 0.06), "trim")
        )
    if name == "city" or name == "articulated":
        parts.append(box((0, gc + H + 0.12, 0.1 * L), (0.6 * W, 0.25, 0.3 * L), "trim"))
    axles = {
        "articulated": [0.16, 0.52, 0.88],
        "coach": [0.18, 0.74, 0.84],
        "school": [0.15, 0.78],
    }.get(name, [0.2, 0.8] if name != "double-decker" else [0.18, 0.75])
    for a in axles:
        parts += _wheel_pair(W / 2 - 0.12, rw, zf + a * L, rw, 0.3)
    return parts


# ---------------------------------------------------------------------------- train
def _train(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["train"][subtype]
    W = r.j(3.0, 0.05)
    H = r.j({"steam": 3.8, "tram": 3.4}.get(name, 3.9), 0.06)
    L = r.j(
        {"diesel": 18.0, "high-speed": 22.0, "steam": 13.0, "tram": 14.0}[name], 0.1
    )
    gc = 0.9 if name != "tram" else 0.5
    zf = -L / 2
    prof = _chamfer_rect(0.16)
    parts: list[Part] = []
    if name == "steam":
        rb = r.j(0.75, 0.08)
        zc = zf + 0.66 * L
        parts.append(
            loft(
                _circle(14),
                [
                    _st(zf + 0.05 * L, rb * 0.95, rb * 0.95, gc + 0.6 + rb),
                    _st(zf + 0.07 * L, rb, rb, gc + 0.6 + rb),
                    _st(zc, rb, rb, gc + 0.6 + rb),
                ],
                "body",
            )
        )
        ys = gc + 0.6 + 1.6 * rb
        parts.append(
            cylinder(
                (0, gc + 0.6 + rb, zf + 0.16 * L),
                (0, ys + r.j(0.9), zf + 0.16 * L),
                0.28,
                "trim",
                sections=10,
            )
        )
        parts.append(
            cylinder(
                (0, gc + 0.6 + rb, zf + 0.40 * L),
                (0, gc + 0.6 + 2.3 * rb, zf + 0.40 * L),
                0.35,
                "trim",
                sections=10,
            )
        )
        parts.append(
            box((0, gc + H * 0.6, zc + 0.17 * L), (W * 0.95, H * 0.8, 0.34 * L), "body")
        )
        parts.append(
            box((0, gc + H * 0.98, zc + 0.17 * L), (W * 1.02, 0.15, 0.36 * L), "trim")
        )
        parts.append(
            box(
                (0, gc + H * 0.68, zc + 0.17 * L),
                (W * 0.97, H * 0.25, 0.2 * L),
                "window",
            )
        )
        parts.append(box((0, gc + 0.3, 0), (W * 0.7, 0.6, 0.95 * L), "trim"))
        parts.append(
            cylinder(
                (0, gc + 0.6 + rb, zf + 0.045 * L),
                (0, gc + 0.6 + rb, zf + 0.04 * L),
                0.25,
                "light",
                sections=10,
            )
        )
        # cowcatcher
        parts.append(
            loft(
                _chamfer_rect(0.1),
                [
                    _st(zf, 0.3 * W / 2, 0.1, 0.25),
                    _st(zf + 0.06 * L, 0.9 * W / 2, 0.7, 0.55),
                ],
                "trim",
            )
        )
        for a in (0.25, 0.42, 0.59):
            parts += _wheel_pair(0.42 * W, 0.85, zf + a * L, 0.85, 0.2, hub=0.75)
        parts += _wheel_pair(0.42 * W, 0.45, zf + 0.09 * L, 0.45, 0.2, hub=0.7)
        parts += _wheel_pair(0.42 * W, 0.5, zf + 0.88 * L, 0.5, 0.2, hub=0.7)
        return parts
    if name == "high-speed":
        nl = r.j(0.22, 0.15) * L
        mid = gc + H / 2
        parts.append(
            loft(
                prof,
                [
                    _st(zf, 0.12 * W / 2, 0.1 * H, gc + 0.18 * H),
                    _st(zf + 0.25 * nl, 0.6 * W / 2, 0.42 * H, gc + 0.28 * H),
                    _st(zf + 0.6 * nl, 0.9 * W / 2, 0.78 * H, gc + 0.42 * H),
                    _st(zf + nl, W / 2, H, mid),
                    _st(-zf, W / 2, H, mid),
                ],
                "body",
            )
        )
        parts.append(
            loft(
                _trapezoid(0.7),
                [
                    _st(zf + 0.35 * nl, 0.5 * W / 2, 0.02, gc + 0.45 * H),
                    _st(zf + 0.72 * nl, 0.78 * W / 2, 0.2 * H, gc + 0.58 * H),
                    _st(zf + 0.8 * nl, 0.8 * W / 2, 0.02, gc + 0.8 * H),
                ],
                "window",
            )
        )
        parts.append(
            box(
                (0, gc + 0.62 * H, 0.5 * (zf + nl - zf)),
                (W + 0.04, 0.22 * H, -2 * zf - nl - 0.3),
                "window",
            )
        )
        parts.append(
            box(
                (0, gc + 0.3 * H, 0.5 * (zf + 0.5 * nl - zf)),
                (W + 0.03, 0.08 * H, -2 * zf - 0.5 * nl),
                "accent",
            )
        )
        parts += pair_x(
            box(
                (0.3 * W, gc + 0.16 * H, zf + 0.12 * nl),
                (0.2 * W, 0.06 * H, 0.1 * nl),
                "light",
            )
        )
        parts.append(box((0, gc + 0.2, 0), (0.8 * W, 0.4, 0.96 * L), "trim"))
        for a in (0.12, 0.22, 0.78, 0.9):
            parts += _wheel_pair(0.4 * W, 0.46, zf + a * L, 0.46, 0.2, hub=0.7)
        return parts
    # diesel locomotive and tram: box body with cab windows
    mid = gc + H / 2
    parts.append(
        loft(
            prof,
            [
                _st(zf, 0.95 * W / 2, 0.9 * H, mid - 0.05 * H),
                _st(zf + 0.02 * L, W / 2, H, mid),
                _st(-zf - 0.02 * L, W / 2, H, mid),
                _st(-zf, 0.95 * W / 2, 0.9 * H, mid - 0.05 * H),
            ],
            "body",
        )
    )
    parts.append(box((0, gc + 0.7 * H, zf - 0.01), (0.8 * W, 0.3 * H, 0.08), "window"))
    parts += pair_x(
        box((0.3 * W, gc + 0.2 * H, zf - 0.02), (0.15 * W, 0.08 * H, 0.06), "light")
    )
    if name == "tram":
        parts.append(box((0, gc + 0.6 * H, 0), (W + 0.04, 0.38 * H, 0.9 * L), "window"))
        parts.append(
            box((0, gc + 0.22 * H, 0), (W + 0.03, 0.08 * H, L * 0.99), "accent")
        )
        parts.append(box((0, gc + H + 0.15, 0), (0.4 * W, 0.3, 0.2 * L), "trim"))
        parts.append(
            cylinder((0, gc + H + 0.3, 0), (0, gc + H + 1.4, 0.1 * L), 0.05, "trim", 6)
        )
        parts.append(box((0, gc + H + 1.4, 0.1 * L), (1.4, 0.06, 0.2), "trim"))
        axles = (0.15, 0.25, 0.75, 0.85)
        rwh = 0.35
    else:
        parts += pair_x(
            box(
                (0.5 * W + 0.01, gc + 0.7 * H, zf + 0.08 * L),
                (0.04, 0.25 * H, 0.08 * L),
                "window",
            )
        )
        parts.append(
            box((0, gc + 0.45 * H, 0.1 * L), (W + 0.03, 0.1 * H, 0.75 * L), "accent")
        )
        parts.append(box((0, gc + H + 0.2, 0.1 * L), (0.6 * W, 0.4, 0.45 * L), "trim"))
        axles = (0.12, 0.22, 0.78, 0.88)
        rwh = 0.5
    parts.append(box((0, gc * 0.5, 0), (0.8 * W, gc * 0.6, 0.95 * L), "trim"))
    for a in axles:
        parts += _wheel_pair(0.4 * W, rwh, zf + a * L, rwh, 0.2, hub=0.7)
    return parts


# ------------------------------------------------------------------------ aeroplane
def _wing(x0, x1, z_le0, chord0, sweep, chord1, y, thick, slot="body", dihedral=0.0):
    """Right wing from span x0 to x1 (planform in x-z), extruded in y; convex."""
    poly = np.array(
        [
            (x0, z_le0),
            (x1, z_le0 + sweep),
            (x1, z_le0 + sweep + chord1),
            (x0, z_le0 + chord0),
        ]
    )
    p = extrude(poly, thick, slot, axis="y", offset=0.0)
    p = p.moved(rot_z(dihedral), (0, 0, 0))
    return p.moved(None, (0, y, 0))


def _aeroplane(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["aeroplane"][subtype]
    cfg = {
        # length, fuselage radius, span, root chord, tip chord, sweep (z of tip LE), wing z, wing y
        "airliner": (38, 2.0, 35, 7.0, 2.0, 8.0, -0.5, -0.9),
        "jumbo": (70, 3.3, 64, 14.0, 4.0, 15.0, -2.0, -1.5),
        "fighter": (16, 0.9, 10, 8.5, 1.0, 6.5, 0.5, 0.0),
        "light-prop": (8, 0.55, 11, 1.6, 1.3, 0.1, -2.0, 0.55),
        "biplane": (7, 0.5, 8.5, 1.4, 1.4, 0.0, -2.0, -0.4),
        "glider": (8, 0.4, 17, 1.0, 0.45, 0.2, -1.3, 0.1),
        "business-jet": (20, 1.1, 16, 3.6, 1.1, 3.5, -1.0, -0.5),
        "transport": (30, 2.2, 40, 5.0, 2.2, 1.0, -3.0, 1.8),
    }[name]
    L, rf, span, c0, c1, sweep, zw, yw = cfg
    L, rf, span = r.j(L, 0.08), r.j(rf, 0.08), r.j(span, 0.12)
    c0, c1, sweep = r.j(c0, 0.1), r.j(c1, 0.15), r.j(sweep, 0.15)
    zf = -L / 2
    parts: list[Part] = []
    tail_up = rf * (0.55 if name not in ("fighter",) else 0.1)
    nose_l = {"fighter": 0.28, "glider": 0.2, "light-prop": 0.1, "biplane": 0.1}.get(
        name, 0.12
    )
    circ = _circle(12)
    parts.append(
        loft(
            circ,
            [
                _st(zf, 0.08 * rf, 0.08 * rf, -0.2 * rf if name != "fighter" else 0.0),
                _st(zf + 0.3 * nose_l * L, 0.62 * rf, 0.6 * rf, -0.08 * rf),
                _st(zf + nose_l * L, rf, rf, 0.0),
                _st(zf + 0.68 * L, rf, rf, 0.0),
                _st(zf + 0.9 * L, 0.55 * rf, 0.6 * rf, tail_up * 0.7),
                _st(-zf, 0.15 * rf, 0.25 * rf, tail_up),
            ],
            "body",
        )
    )
    # cockpit windows
    parts.append(
        ellipsoid(
            (
                0,
                0.55 * rf if name != "fighter" else 0.7 * rf,
                zf + (0.55 if name != "fighter" else 1.3) * nose_l * L,
            ),
            (
                0.62 * rf,
                0.3 * rf if name != "fighter" else 0.55 * rf,
                0.35 * nose_l * L if name != "fighter" else 0.5 * nose_l * L,
            ),
            "window",
            subdiv=1,
        )
    )
    zwl = zf + (0.42 if name != "fighter" else 0.45) * L + zw
    wy = yw * rf if abs(yw) < 1.5 else yw
    if name in ("transport", "light-prop"):  # high wing
        wy = rf * 0.95
    thick = max(0.12 * c0, 0.1) if name != "glider" else 0.12
    dih = {"airliner": 0.08, "jumbo": 0.06, "glider": 0.05, "business-jet": 0.06}.get(
        name, 0.0
    )
    if name == "fighter":  # delta wing from the fuselage side
        parts += pair_x(_wing(0.0, span / 2, zwl, c0, sweep, c1, 0.0, 0.18))
    else:
        parts += pair_x(
            _wing(0.0, span / 2, zwl, c0, sweep, c1, wy, thick, dihedral=dih)
        )
    if name == "biplane":
        parts += pair_x(_wing(0.0, span / 2, zwl - 0.2, c0, 0.0, c1, rf * 2.6, thick))
        for sx in (0.3, 0.8):
            parts += pair_x(
                cylinder(
                    (sx * span / 2, wy, zwl + 0.5 * c0),
                    (sx * span / 2, rf * 2.6, zwl + 0.5 * c0),
                    0.05,
                    "trim",
                    sections=6,
                )
            )
    # tail: horizontal stabilisers and the fin
    ht_span = span * (0.36 if name not in ("glider", "fighter") else 0.3)
    ht_c = c0 * (0.45 if name != "fighter" else 0.4)
    fin_h = (
        rf
        * (2.0 if name not in ("fighter",) else 3.0)
        * (1.2 if name == "glider" else 1.0)
    )
    fin_c = ht_c * 1.3
    z_t = -zf - fin_c * 1.05
    t_tail = name in ("business-jet", "glider", "transport")
    y_ht = tail_up + (fin_h * 0.95 if t_tail else 0.0)
    parts += pair_x(
        _wing(
            0.0,
            ht_span / 2,
            z_t + (0.4 * fin_c if t_tail else 0.1 * fin_c),
            ht_c,
            ht_c * 0.5,
            ht_c * 0.55,
            y_ht,
            max(0.06 * ht_c, 0.06),
        )
    )
    fin = np.array(
        [
            (z_t, tail_up),
            (-zf, tail_up),
            (-zf + 0.1 * fin_c, tail_up + fin_h),
            (z_t + 0.65 * fin_c, tail_up + fin_h),
        ]
    )
    if name == "fighter":
        for s in (-1, 1):
            parts.append(
                extrude(fin, 0.12, "accent", axis="x", offset=0).moved(
                    rot_z(s * 0.3), (s * rf * 0.7, 0, 0)
                )
            )
    else:
        parts.append(extrude(fin, max(0.1 * rf, 0.08), "accent", axis="x"))
    # engines
    eng_r = {"airliner": 0.9, "jumbo": 1.2, "business-jet": 0.5, "transport": 0.8}.get(
        name, 0.0
    )
    if name in ("airliner", "jumbo", "transport"):
        xs = [0.32] if name == "airliner" else [0.27, 0.5]
        for xf in xs:
            xe = xf * span / 2
            ze = (
                zwl + sweep * xf - (1.2 * eng_r if name != "transport" else 0.6 * eng_r)
            )
            ye = wy - (1.1 * eng_r if name != "transport" else -0.1) + dih * xe
            ln = eng_r * (3.2 if name != "transport" else 2.5)
            parts += pair_x(
                cylinder((xe, ye, ze), (xe, ye, ze + ln), eng_r, "trim", sections=12)
            )
            if name == "transport":
                parts += pair_x(
                    cylinder(
                        (xe, ye, ze - 0.1),
                        (xe, ye, ze - 0.15),
                        eng_r * 2.0,
                        "prop",
                        sections=12,
                    )
                )
    if name == "business-jet":
        ze = -zf - 0.3 * L
        parts += pair_x(
            cylinder(
                (rf * 1.35, 0.4 * rf, ze),
                (rf * 1.35, 0.45 * rf, ze + 3.2 * eng_r),
                eng_r,
                "trim",
                sections=12,
            )
        )
        parts += pair_x(
            box(
                (rf * 0.9, 0.4 * rf, ze + 1.6 * eng_r),
                (rf * 0.9, 0.15, 1.4 * eng_r),
                "trim",
            )
        )
    if name == "jumbo":  # upper deck hump
        parts.append(
            ellipsoid(
                (0, 0.75 * rf, zf + 0.26 * L), (0.75 * rf, 0.7 * rf, 0.18 * L), "body"
            )
        )
    if name in ("light-prop", "biplane"):
        parts.append(
            cylinder(
                (0, -0.1 * rf, zf - 0.02),
                (0, -0.1 * rf, zf - 0.06),
                rf * 1.7,
                "prop",
                sections=12,
            )
        )
        parts.append(
            ellipsoid(
                (0, -0.1 * rf, zf), (0.35 * rf, 0.35 * rf, 0.5 * rf), "trim", subdiv=1
            )
        )
        for s in (1,):
            parts += pair_x(
                cylinder(
                    (0.4 * rf, -0.5 * rf, zwl + 0.2 * c0),
                    (1.6 * rf, -2.2 * rf, zwl + 0.2 * c0),
                    0.06,
                    "trim",
                    sections=6,
                )
            )
            parts += pair_x(
                ellipsoid(
                    (1.6 * rf, -2.3 * rf, zwl + 0.2 * c0),
                    (0.12 * rf, 0.4 * rf, 0.4 * rf),
                    "tyre",
                    subdiv=1,
                )
            )
    return parts


# -------------------------------------------------------------------------- bicycle
def _bicycle(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["bicycle"][subtype]
    rw = r.j({"bmx": 0.26, "mountain": 0.36}.get(name, 0.35), 0.05)
    tyre = {"mountain": 0.07, "bmx": 0.06, "cruiser": 0.08}.get(name, 0.035)
    wb = r.j({"tandem": 1.75, "bmx": 0.95, "cruiser": 1.15}.get(name, 1.02), 0.06)
    tr = {"bmx": 0.025, "mountain": 0.024, "cruiser": 0.022}.get(
        name, 0.016
    )  # tube radius
    parts: list[Part] = []
    zF, zR = -wb / 2, wb / 2
    parts += _wheel_center(rw, zF, rw, tyre, hub=0.86)
    parts += _wheel_center(rw, zR, rw, tyre, hub=0.86)
    # key points (y up, z)
    bb = np.array(
        [0.0, rw * r.j(0.85, 0.05), zR - 0.43 * wb if name != "tandem" else 0.1]
    )
    seat_h = r.j(0.95 if name not in ("bmx",) else 0.62, 0.06)
    st_top = np.array([0.0, seat_h - 0.05, bb[2] + 0.16])
    head_top = np.array(
        [0.0, seat_h - 0.02 + (0.08 if name in ("city", "cruiser") else 0.0), zF + 0.22]
    )
    head_bot = np.array([0.0, seat_h - 0.2, zF + 0.17])
    rear = np.array([0.0, rw, zR])
    front = np.array([0.0, rw, zF])
    tubes = [(bb, st_top), (bb, head_bot), (head_bot, head_top)]
    if name != "tandem":
        tubes += [(bb, rear), (st_top, rear)]
    if name in ("city", "cruiser"):
        low = np.array([0.0, rw * 1.25, bb[2] - 0.12])
        tubes += [(low, head_bot * 0.5 + head_top * 0.5)]
    else:
        tubes += [
            (st_top + np.array([0, -0.02, 0]), head_top + np.array([0, -0.05, 0]))
        ]
    if name == "tandem":
        bb2 = np.array([0.0, bb[1], bb[2] + 0.55])
        st2 = np.array([0.0, seat_h - 0.05, bb2[2] + 0.16])
        tubes += [(bb, bb2), (bb2, st2), (st_top, st2), (bb2, rear), (st2, rear)]
    for a, b in tubes:
        parts.append(_tube(a, b, tr, "frame"))
    # fork (pair of blades) and stays
    fk = 0.05 if name != "mountain" else 0.065
    parts += pair_x(
        _tube(
            head_bot + np.array([fk, 0, 0]),
            front + np.array([fk, 0, 0]),
            tr * (1.0 if name != "mountain" else 1.5),
            "frame",
        )
    )
    # handlebar
    hb_w = {"mountain": 0.34, "bmx": 0.32, "cruiser": 0.36}.get(name, 0.22)
    hb_y = head_top[1] + (0.1 if name in ("bmx", "cruiser", "city") else 0.03)
    stem = np.array([0.0, hb_y, head_top[2] - 0.06])
    parts.append(_tube(head_top, stem, tr, "frame"))
    bar_z = stem[2] + (0.1 if name == "cruiser" else 0.0)
    parts.append(
        cylinder((-hb_w, hb_y, bar_z), (hb_w, hb_y, bar_z), 0.012, "trim", sections=6)
    )
    parts += pair_x(
        cylinder(
            (hb_w * 0.75, hb_y, bar_z), (hb_w, hb_y, bar_z), 0.02, "saddle", sections=6
        )
    )
    if name == "road":
        parts += pair_x(
            _tube(
                (hb_w * 0.95, hb_y, bar_z),
                (hb_w * 0.95, hb_y - 0.1, bar_z - 0.08),
                0.012,
                "trim",
            )
        )

    def saddle(p):
        parts.append(_tube(p, p + np.array([0, 0.08, -0.02]), 0.012, "trim"))
        parts.append(
            ellipsoid(
                p + np.array([0, 0.1, -0.02]), (0.07, 0.03, 0.13), "saddle", subdiv=1
            )
        )

    saddle(st_top)
    if name == "tandem":
        saddle(st2)
        parts.append(
            cylinder(
                (-hb_w, st2[1] + 0.05, st_top[2] + 0.1),
                (hb_w, st2[1] + 0.05, st_top[2] + 0.1),
                0.012,
                "trim",
                sections=6,
            )
        )
    # crank, pedals
    parts.append(
        cylinder((-0.04, bb[1], bb[2]), (0.04, bb[1], bb[2]), 0.1, "metal", sections=12)
    )
    parts += pair_x(box((0.1, bb[1] - 0.12, bb[2]), (0.08, 0.02, 0.05), "trim"))
    parts += pair_x(
        _tube((0.05, bb[1], bb[2]), (0.06, bb[1] - 0.12, bb[2]), 0.01, "metal")
    )
    if name == "city":  # basket and rack
        parts.append(
            box((0, head_top[1] - 0.05, zF + 0.02), (0.3, 0.22, 0.24), "accent")
        )
        parts.append(box((0, rw * 1.6, zR - 0.05), (0.14, 0.02, 0.35), "trim"))
    if name in ("city", "cruiser"):  # fenders
        for zc in (zF, zR):
            parts.append(
                box((0, 2 * rw + 0.03, zc), (tyre * 1.6, 0.02, rw * 0.9), "accent")
            )
    return parts


# ------------------------------------------------------------------------ motorbike
def _motorbike(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["motorbike"][subtype]
    rw = r.j({"scooter": 0.22, "dirt": 0.36, "cruiser": 0.33}.get(name, 0.31), 0.05)
    tw = {"scooter": 0.11, "dirt": 0.1, "cruiser": 0.15, "touring": 0.15}.get(
        name, 0.14
    )
    wb = r.j({"scooter": 1.3, "cruiser": 1.65, "dirt": 1.45}.get(name, 1.42), 0.05)
    zF, zR = -wb / 2, wb / 2
    parts: list[Part] = []
    parts += _wheel_center(rw, zF, rw, tw, hub=0.62)
    parts += _wheel_center(rw, zR, rw, tw, hub=0.62)
    seat_y = r.j({"dirt": 0.95, "cruiser": 0.68, "scooter": 0.78}.get(name, 0.82), 0.05)
    # fork
    top = np.array([0.0, seat_y + 0.2, zF + 0.28])
    parts += pair_x(
        _tube(np.array([0.09, rw, zF]), top + np.array([0.09, 0, 0]), 0.028, "metal")
    )
    bar_w = 0.38 if name != "sport" else 0.3
    bar_y = top[1] + (0.15 if name == "cruiser" else 0.05)
    parts.append(
        cylinder(
            (-bar_w, bar_y, top[2] + 0.05),
            (bar_w, bar_y, top[2] + 0.05),
            0.016,
            "trim",
            6,
        )
    )
    parts += pair_x(
        cylinder(
            (bar_w * 0.7, bar_y, top[2] + 0.05),
            (bar_w, bar_y, top[2] + 0.05),
            0.025,
            "saddle",
            6,
        )
    )
    # headlight
    parts.append(
        ellipsoid(
            (0, top[1] - 0.08, top[2] - 0.1), (0.09, 0.09, 0.06), "light", subdiv=1
        )
    )
    if name == "scooter":
        parts.append(box((0, rw * 0.9, 0.0), (0.3, 0.08, wb * 0.55), "body"))  # floor
        parts.append(
            loft(
                _chamfer_rect(0.3),
                [
                    _st(zF + 0.15, 0.2, 0.7, rw + 0.45),
                    _st(zF + 0.3, 0.24, 0.8, rw + 0.4),
                ],
                "body",
            )
        )
        parts.append(
            ellipsoid((0, seat_y - 0.15, zR - 0.25), (0.2, 0.22, 0.45), "body")
        )
        parts.append(
            ellipsoid(
                (0, seat_y + 0.03, zR - 0.3), (0.17, 0.06, 0.32), "saddle", subdiv=1
            )
        )
        parts.append(
            ellipsoid((0, 2 * rw + 0.05, zF), (0.1, 0.05, 0.25), "body", subdiv=1)
        )
        return parts
    # engine block, tank, seat, rear frame, exhaust
    eng_c = np.array([0.0, rw * 1.05, -0.02 * wb])
    parts.append(box(eng_c, (0.3, 0.34, 0.45), "metal", R=rot_x(0.2)))
    parts.append(
        cylinder(
            (-0.16, eng_c[1] + 0.05, eng_c[2] + 0.05),
            (0.16, eng_c[1] + 0.05, eng_c[2] + 0.05),
            0.13,
            "trim",
            sections=10,
        )
    )
    tank_y = seat_y + (0.03 if name != "cruiser" else 0.12)
    parts.append(ellipsoid((0, tank_y, zF + 0.55), (0.17, 0.13, 0.3), "body"))
    seat_len = {"cruiser": 0.35, "touring": 0.5}.get(name, 0.45)
    parts.append(
        ellipsoid(
            (0, seat_y, zF + 0.9 + seat_len * 0.4),
            (0.15, 0.06, seat_len),
            "saddle",
            subdiv=1,
        )
    )
    parts.append(
        _tube(
            np.array([0, rw, zR]),
            np.array([0, seat_y - 0.05, zF + 0.95]),
            0.035,
            "metal",
        )
    )
    parts.append(
        box((0, seat_y - 0.08, zR - 0.2), (0.22, 0.1, 0.5), "body", R=rot_x(-0.2))
    )
    parts += pair_x(
        cylinder(
            (0.18, rw * 0.75, zF + 0.8),
            (0.2, rw * 0.95, zR + 0.15),
            0.045,
            "metal",
            sections=8,
        )
    )
    parts.append(
        box((0, 2 * rw + 0.04, zF), (0.12, 0.03, 0.45), "body")
    )  # front fender
    if name == "sport":
        parts.append(
            loft(
                _chamfer_rect(0.4),
                [
                    _st(zF + 0.2, 0.1, 0.25, seat_y - 0.05),
                    _st(zF + 0.4, 0.2, 0.45, seat_y - 0.1),
                    _st(zF + 0.75, 0.18, 0.4, seat_y - 0.15),
                ],
                "body",
            )
        )
        parts.append(
            box(
                (0, seat_y + 0.22, zF + 0.3), (0.22, 0.16, 0.03), "window", R=rot_x(0.6)
            )
        )
    if name == "touring":
        parts.append(
            loft(
                _chamfer_rect(0.4),
                [
                    _st(zF + 0.15, 0.2, 0.4, seat_y + 0.05),
                    _st(zF + 0.4, 0.32, 0.6, seat_y),
                ],
                "body",
            )
        )
        parts.append(
            box((0, seat_y + 0.38, zF + 0.25), (0.4, 0.3, 0.03), "window", R=rot_x(0.5))
        )
        parts.append(box((0, seat_y + 0.12, zR - 0.05), (0.4, 0.28, 0.35), "accent"))
        parts += pair_x(
            box((0.24, seat_y - 0.2, zR - 0.2), (0.14, 0.3, 0.45), "accent")
        )
    if name == "dirt":
        parts.append(box((0, 2 * rw + 0.15, zF + 0.05), (0.12, 0.03, 0.4), "body"))
        parts.append(box((0, seat_y - 0.05, zR - 0.1), (0.14, 0.04, 0.55), "body"))
    if name == "cruiser":
        parts.append(
            box((0, seat_y - 0.05, zR - 0.05), (0.28, 0.06, 0.5), "body", R=rot_x(0.25))
        )
        parts.append(
            _tube(
                np.array([0, seat_y + 0.05, zR - 0.1]),
                np.array([0, seat_y + 0.35, zR - 0.05]),
                0.03,
                "metal",
            )
        )
    return parts


# ----------------------------------------------------------------------------- boat
def _hull(L, W, D, bow_rise, stern_w, zf=None, slot="hull", deep=0.5):
    """Solid hull: V/U cross-section lofted along z, pointed bow at -z, transom at +z."""
    zf = -L / 2 if zf is None else zf
    prof = np.array(
        [
            (1, 0),
            (0.93, -0.5),
            (0.6, -0.85),
            (0.0, -1.0),
            (-0.6, -0.85),
            (-0.93, -0.5),
            (-1, 0),
            (-0.5, 0.02),
            (0.5, 0.02),
        ],
        dtype=np.float64,
    )
    return loft(
        prof,
        [
            _st(zf, 0.03 * W / 2, (1 - deep * 0.8) * D, D + bow_rise),
            _st(zf + 0.12 * L, 0.55 * W / 2, 0.75 * D, D + 0.5 * bow_rise),
            _st(zf + 0.35 * L, W / 2, D, D + 0.1 * bow_rise),
            _st(zf + 0.8 * L, W / 2, D, D),
            _st(zf + L, stern_w * W / 2, 0.85 * D, D),
        ],
        slot,
    )


def _boat(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["boat"][subtype]
    parts: list[Part] = []
    if name == "canoe":
        L, W, D = r.j(5.0), r.j(0.85, 0.08), r.j(0.38)
        prof = np.array(
            [(1, 0), (0.8, -0.6), (0.0, -1.0), (-0.8, -0.6), (-1, 0), (0, 0.03)]
        )
        parts.append(
            loft(
                prof,
                [
                    _st(-L / 2, 0.02, 0.5 * D, D + 0.12),
                    _st(-L / 2 + 0.15 * L, 0.6 * W / 2, 0.85 * D, D + 0.04),
                    _st(0, W / 2, D, D),
                    _st(L / 2 - 0.15 * L, 0.6 * W / 2, 0.85 * D, D + 0.04),
                    _st(L / 2, 0.02, 0.5 * D, D + 0.12),
                ],
                "hull",
            )
        )
        parts.append(box((0, D + 0.02, 0), (0.7 * W, 0.02, 0.6 * L), "deck"))
        for zc in (-0.2 * L, 0.2 * L):
            parts.append(box((0, D + 0.03, zc), (W * 0.9, 0.04, 0.12), "trim"))
        parts.append(
            cylinder(
                (-0.02, D + 0.25, -0.1 * L),
                (0.02, D + 0.05, 0.15 * L),
                0.025,
                "trim",
                6,
            )
        )
        return parts
    if name == "catamaran":
        L, W, D = r.j(9.0), r.j(4.5, 0.08), r.j(0.9)
        for s in (1,):
            hull = _hull(L, 0.25 * W, D, 0.3, 0.6)
            parts += pair_x(hull.moved(None, (0.38 * W, 0, 0)))
        parts.append(box((0, D + 0.15, 0.05 * L), (0.95 * W, 0.2, 0.5 * L), "deck"))
        parts.append(box((0, D + 0.6, 0.1 * L), (0.4 * W, 0.7, 0.3 * L), "cabin"))
        parts.append(box((0, D + 0.75, -0.03 * L), (0.38 * W, 0.3, 0.03 * L), "window"))
        mast_h = r.j(12.0, 0.1)
        parts.append(
            cylinder((0, D, -0.05 * L), (0, D + mast_h, -0.05 * L), 0.1, "trim", 8)
        )
        sail = np.array(
            [
                (-0.05 * L + 0.1, D + 1.5),
                (-0.05 * L + 0.1, D + mast_h * 0.95),
                (0.38 * L, D + 1.5),
            ]
        )
        parts.append(extrude(sail, 0.06, "sail", axis="x"))
        return parts
    if name == "ferry":
        L, W, D = r.j(40.0), r.j(9.0, 0.08), r.j(3.5)
        parts.append(_hull(L, W, D, 1.5, 0.9, deep=0.3))
        z0, z1 = -0.25 * L, 0.45 * L
        y = D
        for k in range(3):
            h = 2.6 if k < 2 else r(1.2, 2.6)
            sc = 1 - 0.12 * k - (0.2 if k == 2 else 0.0)
            zc = 0.5 * (z0 + z1) + 0.05 * k * L
            parts.append(
                box((0, y + h / 2, zc), (W * 0.9 * sc, h, (z1 - z0) * sc), "cabin")
            )
            parts.append(
                box(
                    (0, y + h * 0.55, zc),
                    (W * 0.9 * sc + 0.06, h * 0.35, (z1 - z0) * sc * 0.94),
                    "window",
                )
            )
            y += h
        parts.append(
            cylinder(
                (0, y - 0.5, 0.22 * L),
                (0, y + r.j(3.0), 0.25 * L),
                1.3,
                "accent",
                12,
                radius2=1.0,
            )
        )
        return parts
    if name == "sailboat":
        L, W, D = r.j(9.0), r.j(3.0, 0.08), r.j(1.3)
        parts.append(_hull(L, W, D, 0.5, 0.7))
        parts.append(box((0, D + 0.35, 0.1 * L), (0.55 * W, 0.7, 0.3 * L), "cabin"))
        parts.append(
            box((0, D + 0.45, 0.1 * L), (0.55 * W + 0.04, 0.22, 0.26 * L), "window")
        )
        mast_h = r.j(11.0, 0.12)
        zm = -0.12 * L
        parts.append(cylinder((0, D, zm), (0, D + mast_h, zm), 0.1, "trim", 8))
        parts.append(
            cylinder((0, D + 1.2, zm), (0, D + 1.2, zm + 0.45 * L), 0.07, "trim", 6)
        )
        main = np.array(
            [
                (zm + 0.1, D + 1.3),
                (zm + 0.1, D + mast_h * 0.97),
                (zm + 0.44 * L, D + 1.3),
            ]
        )
        jib = np.array(
            [
                (-L / 2 + 0.2, D + 0.9),
                (zm - 0.15, D + mast_h * 0.8),
                (zm - 0.15, D + 1.1),
            ]
        )
        parts.append(extrude(main, 0.06, "sail", axis="x"))
        parts.append(extrude(jib, 0.05, "sail", axis="x"))
        return parts
    if name == "motorboat":
        L, W, D = r.j(7.0), r.j(2.5, 0.08), r.j(1.1)
        parts.append(_hull(L, W, D, 0.35, 0.92))
        parts.append(
            loft(
                _trapezoid(0.75),
                [
                    _st(-0.12 * L, 0.4 * W, 0.05, D),
                    _st(0.02 * L, 0.4 * W, r.j(0.9), D),
                    _st(0.25 * L, 0.4 * W, r.j(0.9), D),
                ],
                "window",
            )
        )
        parts.append(box((0, D + 0.95, 0.13 * L), (0.65 * W, 0.1, 0.26 * L), "cabin"))
        parts.append(
            box((0, D * 0.9, 0.5 * L + 0.15), (0.4, 0.7, 0.3), "trim")
        )  # outboard
        return parts
    # rowboat
    L, W, D = r.j(3.6), r.j(1.4, 0.08), r.j(0.55)
    parts.append(_hull(L, W, D, 0.2, 0.55))
    parts.append(box((0, D + 0.01, 0.05 * L), (0.8 * W, 0.02, 0.7 * L), "deck"))
    for zc in (-0.15 * L, 0.18 * L):
        parts.append(box((0, D + 0.06, zc), (W * 0.95, 0.05, 0.25), "trim"))
    parts += pair_x(
        cylinder(
            (0.45 * W, D + 0.1, -0.1 * L), (1.0 * W, D - 0.2, 0.1 * L), 0.03, "trim", 6
        )
    )
    return parts


# --------------------------------------------------------------------------- bottle
def _bottle(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["bottle"][subtype]
    parts: list[Part] = []
    if name in ("flask", "liquor"):
        H, Wb, Db = (
            r.j(0.24 if name == "flask" else 0.28),
            r.j(0.12 if name == "flask" else 0.085),
            0.0,
        )
        Db = Wb * (0.38 if name == "flask" else 1.0)
        prof = _chamfer_rect(0.35 if name == "flask" else 0.12)
        prof = np.stack([prof[:, 0], prof[:, 1] * 2], 1)  # (x, z) in [-1, 1]
        hb = 0.72 * H
        parts.append(
            loft(
                prof,
                [
                    (0.0, Wb / 2 * 0.95, Db / 2 * 0.95, 0, 0),
                    (0.01 * H, Wb / 2, Db / 2, 0, 0),
                    (hb * 0.95, Wb / 2, Db / 2, 0, 0),
                    (hb, Wb / 2 * 0.75, Db / 2 * 0.8, 0, 0),
                    (
                        hb * 1.04,
                        0.025 * H / 0.25,
                        0.025 * H / 0.25 * min(1, Db / Wb * 2),
                        0,
                        0,
                    ),
                ],
                "glass",
                axis="y",
            )
        )
        parts.append(
            lathe([0.02, 0.02, 0.017], [hb, H * 0.9, H * 0.9], "glass", sections=12)
        )
        parts.append(lathe([0.021, 0.021], [H * 0.88, H], "cap", sections=12))
        parts.append(
            box((0, 0.4 * hb, -Db / 2 - 0.002), (Wb * 0.8, 0.4 * hb, 0.004), "label")
        )
        return parts
    # (profile radii at heights, as fractions of H and R): lathe bottles
    spec = {
        "wine": (
            [0.96, 1.0, 1.0, 0.92, 0.4, 0.27, 0.27, 0.3],
            [0, 0.02, 0.6, 0.66, 0.76, 0.8, 0.96, 0.99],
            0.3,
            0.037,
        ),
        "beer": (
            [0.95, 1.0, 1.0, 0.85, 0.42, 0.34, 0.34, 0.38],
            [0, 0.02, 0.55, 0.65, 0.76, 0.8, 0.95, 0.97],
            0.23,
            0.031,
        ),
        "water": (
            [0.9, 1.0, 0.92, 1.0, 0.92, 1.0, 0.9, 0.45, 0.45],
            [0, 0.05, 0.2, 0.35, 0.5, 0.62, 0.72, 0.88, 0.95],
            0.24,
            0.035,
        ),
        "soda": (
            [0.85, 1.0, 0.8, 1.0, 0.7, 0.32, 0.32],
            [0, 0.1, 0.3, 0.5, 0.7, 0.85, 0.95],
            0.3,
            0.05,
        ),
        "jug": (
            [0.95, 1.0, 1.0, 0.85, 0.35, 0.35],
            [0, 0.03, 0.62, 0.75, 0.88, 0.97],
            0.27,
            0.08,
        ),
        "squat": (
            [0.95, 1.0, 1.0, 0.9, 0.45, 0.45],
            [0, 0.03, 0.6, 0.72, 0.82, 0.92],
            0.2,
            0.045,
        ),
    }[name]
    rad, hts, H, R = spec
    H, R = r.j(H), r.j(R)
    rad = np.array(rad) * R
    hts = np.array(hts) * H
    parts.append(lathe(rad, hts, "glass", sections=18))
    top = hts[-1]
    parts.append(
        lathe([rad[-1] * 1.08, rad[-1] * 1.08], [top - 0.06 * H, H], "cap", sections=12)
    )
    lab0, lab1 = (0.15, 0.5) if name != "water" else (0.36, 0.48)
    parts.append(
        lathe([R * 1.015, R * 1.015], [lab0 * H, lab1 * H], "label", sections=18)
    )
    if name == "jug":  # handle at the back (+z), symmetric in x
        parts.append(
            torus(
                (0, 0.62 * H, R * 0.95),
                0.17 * H,
                0.02 * H,
                "glass",
                "x",
                n_major=14,
                n_minor=6,
            )
        )
    return parts


# ---------------------------------------------------------------------------- chair
def _legs4(xw, zd, h, r_, slot="wood", splay=0.0, square=True):
    parts = []
    for zs in (-1, 1):
        top = np.array([xw, h, zs * zd])
        bot = np.array([xw + splay, 0.0, zs * (zd + splay)])
        if square:
            c = 0.5 * (top + bot)
            parts += pair_x(box(c, (2 * r_, h, 2 * r_), slot))
        else:
            parts += pair_x(_tube(bot, top, r_, slot))
    return parts


def _chair(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["chair"][subtype]
    W, D = r.j(0.46, 0.08), r.j(0.44, 0.08)
    sh = r.j(
        {"bar-stool": 0.75, "lounge": 0.32, "high-chair": 0.72, "armchair": 0.4}.get(
            name, 0.45
        ),
        0.06,
    )
    bh = r.j(
        {"wingback": 0.75, "bar-stool": 0.3, "lounge": 0.55, "folding": 0.38}.get(
            name, 0.45
        ),
        0.1,
    )
    st = r.j(0.05 if name not in ("armchair", "wingback", "lounge") else 0.15, 0.15)
    parts: list[Part] = []
    if name in ("armchair", "wingback", "lounge"):
        W, D = W * 1.6, D * 1.6 if name != "lounge" else D * 2.0
        parts.append(box((0, sh - st / 2, 0), (W, st, D), "fabric"))
        parts.append(box((0, sh * 0.4, 0.02), (W * 0.96, sh * 0.5, D * 0.94), "fabric"))
        tilt = 0.1 if name != "lounge" else 0.45
        parts.append(
            box((0, sh + bh / 2, D / 2 - 0.08), (W, bh, 0.16), "fabric", R=rot_x(-tilt))
        )
        arm_h = 0.22 if name != "lounge" else 0.15
        parts += pair_x(
            box(
                (W / 2 - 0.06, sh + arm_h / 2 - 0.02, 0),
                (0.13, arm_h + st, D),
                "fabric",
            )
        )
        if name == "wingback":
            parts += pair_x(
                box(
                    (W / 2 - 0.06, sh + bh * 0.7, D / 2 - 0.2),
                    (0.1, bh * 0.6, 0.3),
                    "fabric",
                )
            )
        parts.append(box((0, sh + 0.02, -0.03), (W * 0.72, 0.06, D * 0.85), "cushion"))
        parts += _legs4(W / 2 - 0.05, D / 2 - 0.05, sh * 0.15, 0.025)
        return parts
    if name == "office":
        parts.append(box((0, sh, 0), (W * 1.05, 0.07, D), "fabric"))
        parts.append(
            box(
                (0, sh + 0.12 + bh / 2, D / 2 + 0.02),
                (W, bh, 0.06),
                "fabric",
                R=rot_x(-0.12),
            )
        )
        parts.append(_tube((0, sh - 0.05, 0.0), (0, 0.1, 0.0), 0.03, "metal"))
        parts.append(
            _tube(
                (0, sh - 0.02, D / 2 - 0.05),
                (0, sh + 0.14, D / 2 + 0.02),
                0.02,
                "metal",
            )
        )
        for k in range(5):
            a = 2 * np.pi * k / 5
            end = np.array([0.3 * np.sin(a), 0.06, 0.3 * np.cos(a)])
            parts.append(_tube((0, 0.1, 0), end, 0.02, "trim", 6))
            parts.append(
                ellipsoid(
                    end - np.array([0, 0.03, 0]),
                    (0.025, 0.025, 0.025),
                    "trim",
                    subdiv=0,
                )
            )
        parts += pair_x(
            box((W / 2 + 0.02, sh + 0.18, 0.0), (0.05, 0.04, D * 0.6), "trim")
        )
        parts += pair_x(
            _tube(
                (W / 2 + 0.02, sh, 0.05), (W / 2 + 0.02, sh + 0.17, 0.05), 0.015, "trim"
            )
        )
        return parts
    if name == "bar-stool":
        parts.append(lathe([0.2, 0.2], [sh - 0.05, sh], "fabric", sections=16))
        parts += _legs4(0.12, 0.12, sh - 0.02, 0.014, "metal", splay=0.06, square=False)
        parts.append(
            torus((0, 0.28 * sh, 0), 0.16, 0.012, "metal", "y", n_major=16, n_minor=4)
        )
        parts.append(box((0, sh + 0.18, 0.17), (0.32, 0.1, 0.03), "fabric"))
        parts += pair_x(_tube((0.1, sh, 0.15), (0.1, sh + 0.15, 0.17), 0.012, "metal"))
        return parts
    slot = {"stacking": "fabric"}.get(name, "wood")
    parts.append(
        box((0, sh - st / 2, 0), (W, st, D), slot if name != "folding" else "metal")
    )
    if name == "rocking":
        for s in (1,):
            prof = _circle(6) * 0.02
            arc = np.linspace(-1, 1, 7)
            stations = [(0.35 * a * 1.25, 1, 1, 0, 0.06 * a * a) for a in arc]
            parts += pair_x(
                loft(prof, stations, "wood").moved(None, (W / 2 - 0.03, 0.02, 0))
            )
        parts += _legs4(W / 2 - 0.03, D / 2 - 0.03, sh - st, 0.018, square=False)
    elif name == "folding":
        for zs in (-1, 1):
            parts += pair_x(
                _tube(
                    (W / 2 - 0.02, 0, zs * D / 2),
                    (W / 2 - 0.02, sh, -zs * D / 2 * 0.8),
                    0.014,
                    "metal",
                )
            )
    elif name == "stacking":
        for zs in (-1, 1):
            parts += pair_x(
                _tube(
                    (W / 2 - 0.03, 0.01, zs * D / 2),
                    (W / 2 - 0.03, sh - st, zs * D / 2 * 0.85),
                    0.013,
                    "metal",
                )
            )
        parts += pair_x(
            _tube(
                (W / 2 - 0.03, 0.01, -D / 2),
                (W / 2 - 0.03, 0.01, D / 2),
                0.013,
                "metal",
            )
        )
    elif name == "high-chair":
        parts += _legs4(
            W / 2 - 0.02, D / 2 - 0.02, sh - st, 0.02, splay=0.08, square=False
        )
        parts.append(box((0, sh + 0.2, -D / 2 - 0.08), (W * 1.1, 0.03, 0.25), "accent"))
        parts += pair_x(box((W / 2, sh + 0.1, 0.0), (0.03, 0.2, D * 0.8), "wood"))
        parts.append(box((0, sh * 0.35, -D / 2 - 0.04), (W, 0.03, 0.08), "wood"))
    else:  # dining: square legs
        parts += _legs4(W / 2 - 0.03, D / 2 - 0.03, sh - st, 0.02)
    # backrest: two posts, a top rail, slats
    bz = D / 2 - 0.02
    tilt = 0.08 if name != "folding" else 0.12
    Rb = rot_x(-tilt)
    post = lambda x: box(
        (x, sh + bh / 2, bz + 0.5 * bh * math.sin(tilt)),
        (0.035, bh, 0.035),
        slot if name != "stacking" else "metal",
        R=Rb,
    )
    parts += pair_x(post(W / 2 - 0.02))
    parts.append(
        box(
            (0, sh + bh * 0.88, bz + bh * 0.88 * math.sin(tilt)),
            (W, bh * 0.22, 0.03),
            slot if name != "folding" else "metal",
            R=Rb,
        )
    )
    if name in ("dining", "rocking", "high-chair"):
        for x in (-0.15, 0.0, 0.15):
            parts.append(
                box(
                    (x * W / 0.46, sh + bh * 0.42, bz + bh * 0.42 * math.sin(tilt)),
                    (0.03, bh * 0.75, 0.02),
                    slot,
                    R=Rb,
                )
            )
    elif name == "stacking":
        parts.append(
            box(
                (0, sh + bh * 0.55, bz + bh * 0.55 * math.sin(tilt)),
                (W * 0.95, bh * 0.45, 0.03),
                "fabric",
                R=Rb,
            )
        )
    else:
        parts.append(
            box(
                (0, sh + bh * 0.45, bz + bh * 0.45 * math.sin(tilt)),
                (W, bh * 0.15, 0.025),
                "metal",
                R=Rb,
            )
        )
    return parts


# ---------------------------------------------------------------------- diningtable
def _diningtable(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["diningtable"][subtype]
    H = r.j(0.75, 0.05)
    W = r.j(
        {"square": 0.9, "round-pedestal": 1.1, "oval": 1.8, "trestle": 2.2}.get(
            name, 1.7
        ),
        0.12,
    )
    D = r.j(
        {"square": 0.9, "round-pedestal": 1.1, "oval": 1.0, "trestle": 0.85}.get(
            name, 0.9
        ),
        0.1,
    )
    if name == "square":
        D = W * r(0.95, 1.05)
    tt = r.j(0.045, 0.2)
    parts: list[Part] = []
    top_slot = "glass" if name == "glass-top" else "wood"
    if name in ("round-pedestal", "oval"):
        t = 2 * np.pi * (np.arange(24) + 0.5) / 24
        prof = np.stack([np.cos(t) * W / 2, np.sin(t) * D / 2], 1)
        parts.append(
            loft(prof, [(H - tt, 1, 1, 0, 0), (H, 1, 1, 0, 0)], top_slot, axis="y")
        )
    else:
        parts.append(box((0, H - tt / 2, 0), (W, tt, D), top_slot))
    if name == "round-pedestal":
        parts.append(_tube((0, 0.05, 0), (0, H - tt, 0), r.j(0.06), "wood", 12))
        for k in range(4):
            a = np.pi / 4 + k * np.pi / 2
            parts.append(
                box(
                    (0.18 * np.sin(a), 0.03, 0.18 * np.cos(a)),
                    (0.08, 0.06, 0.45),
                    "wood",
                    R=rot_y(a),
                )
            )
        return parts
    if name == "trestle":
        for xs in (1,):
            x = W / 2 - 0.2
            parts += pair_x(box((x, (H - tt) / 2, 0), (0.08, H - tt, 0.1), "wood"))
            parts += pair_x(box((x, 0.04, 0), (0.1, 0.08, D * 0.85), "wood"))
            parts += pair_x(box((x, H - tt - 0.04, 0), (0.1, 0.06, D * 0.8), "wood"))
        parts.append(box((0, 0.3, 0), (W - 0.4, 0.08, 0.06), "wood"))
        return parts
    lr = 0.03 if name != "glass-top" else 0.015
    inset = 0.06 if name != "oval" else 0.25
    leg_slot = "wood" if name != "glass-top" else "metal"
    parts += _legs4(
        W / 2 - inset, D / 2 - 0.06, H - tt, lr, leg_slot, square=name != "glass-top"
    )
    if name in ("rectangular", "square"):
        parts.append(box((0, H - tt - 0.05, 0), (W - 2 * inset, 0.1, D - 0.14), "wood"))
    if name == "glass-top":
        parts.append(box((0, H - tt - 0.02, 0), (W - 0.1, 0.03, D - 0.1), "metal"))
    return parts


# ----------------------------------------------------------------------------- sofa
def _sofa(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["sofa"][subtype]
    seats = {
        "three-seat": 3,
        "loveseat": 2,
        "club": 1,
        "chesterfield": 3,
        "armless": 3,
        "double-chaise": 3,
    }[name]
    sw = r.j(0.62, 0.08)
    arm = (
        r.j(0.2 if name not in ("armless",) else 0.0, 0.2) if name != "armless" else 0.0
    )
    W = seats * sw + 2 * arm
    D = r.j(0.9, 0.08)
    sh = r.j(0.42 if name != "armless" else 0.32, 0.08)
    bh = r.j(0.42 if name != "chesterfield" else 0.35, 0.12)
    lh = r.j(0.1, 0.3)
    parts: list[Part] = []
    parts.append(
        box((0, lh + (sh - lh - 0.12) / 2, 0), (W, sh - lh - 0.12, D), "fabric")
    )
    bd = r.j(0.2, 0.15)
    parts.append(
        box(
            (0, sh + bh / 2 - 0.05, D / 2 - bd / 2),
            (W, bh + 0.1 + (sh - lh - 0.12) * 0.0, bd),
            "fabric",
            R=rot_x(-0.05),
        )
    )
    parts.append(box((0, (sh + lh) / 2, D / 2 - bd / 2), (W, sh - lh, bd), "fabric"))
    cz = -bd / 2 + 0.02
    cd = D - bd - 0.02
    xs = [(k - (seats - 1) / 2) * sw for k in range(seats)]
    for x in xs:
        if x > 1e-9:
            parts += pair_x(box((x, sh - 0.06, cz), (sw - 0.03, 0.14, cd), "cushion"))
            parts += pair_x(
                box(
                    (x, sh + bh * 0.45, D / 2 - bd - 0.05),
                    (sw - 0.04, bh * 0.75, 0.12),
                    "cushion",
                )
            )
        elif abs(x) < 1e-9:
            parts.append(box((0, sh - 0.06, cz), (sw - 0.03, 0.14, cd), "cushion"))
            parts.append(
                box(
                    (0, sh + bh * 0.45, D / 2 - bd - 0.05),
                    (sw - 0.04, bh * 0.75, 0.12),
                    "cushion",
                )
            )
    if arm > 0:
        ah = r.j(0.25 if name != "chesterfield" else bh, 0.15)
        parts += pair_x(
            box(
                (W / 2 - arm / 2, lh + (sh + ah - lh) / 2, 0),
                (arm, sh + ah - lh, D),
                "fabric",
            )
        )
        if name == "chesterfield":
            parts += pair_x(
                cylinder(
                    (W / 2 - arm / 2, sh + ah, -D / 2),
                    (W / 2 - arm / 2, sh + ah, D / 2),
                    arm * 0.6,
                    "fabric",
                    12,
                )
            )
    if name == "double-chaise":
        ext = r.j(0.6, 0.15)
        parts += pair_x(
            box(
                (
                    W / 2 - sw / 2 - arm,
                    lh + (sh - lh) / 2 - 0.03,
                    -D / 2 - ext / 2 + 0.02,
                ),
                (sw, sh - lh - 0.06, ext),
                "cushion",
            )
        )
    parts += _legs4(W / 2 - 0.06, D / 2 - 0.06, lh, 0.025, "wood")
    return parts


# ------------------------------------------------------------------------ tvmonitor
def _tvmonitor(subtype: int, r: _R) -> list[Part]:
    name = P3D_SUBTYPE_NAMES["tvmonitor"][subtype]
    parts: list[Part] = []
    if name == "crt":
        W = r.j(0.45, 0.12)
        H = W * r(0.82, 0.9)
        Dp = W * r.j(0.95, 0.1)
        y0 = 0.08
        parts.append(
            loft(
                _chamfer_rect(0.1),
                [
                    _st(-Dp / 2, W / 2, H, y0 + H / 2),
                    _st(-Dp / 2 + 0.15 * Dp, W / 2, H, y0 + H / 2),
                    _st(Dp / 2, 0.55 * W / 2, 0.55 * H, y0 + H * 0.55),
                ],
                "case",
            )
        )
        parts.append(
            box((0, y0 + H / 2, -Dp / 2 - 0.005), (W * 0.82, H * 0.78, 0.012), "screen")
        )
        parts.append(box((0, y0 / 2, 0.0), (W * 0.6, y0, Dp * 0.6), "case"))
        return parts
    W = r.j({"flat-tv": 1.1, "desktop-monitor": 0.55, "wall-panel": 1.2}[name], 0.12)
    aspect = r(0.55, 0.62) if name != "desktop-monitor" else r(0.58, 0.75)
    H = W * aspect
    th = r.j(0.05 if name != "desktop-monitor" else 0.04, 0.2)
    bez = r.j(0.025, 0.3) * W
    if name == "wall-panel":
        y0 = 0.0
    else:
        y0 = r.j(0.12 if name == "flat-tv" else 0.16, 0.2)
    tilt = 0.0 if name != "desktop-monitor" else r(-0.05, 0.15)
    Rt = rot_x(tilt)
    c = np.array([0, y0 + H / 2, 0])
    parts.append(box(c, (W, H, th), "case", R=Rt))
    parts.append(
        box(
            c + Rt @ np.array([0, 0, -th / 2 - 0.004]),
            (W - 2 * bez, H - 2 * bez, 0.01),
            "screen",
            R=Rt,
        )
    )
    if name == "flat-tv":
        parts.append(box((0, y0 / 2 + 0.02, 0.02), (0.08, y0, 0.04), "case"))
        parts.append(box((0, 0.01, 0.02), (W * r(0.3, 0.5), 0.02, 0.25), "case"))
    elif name == "desktop-monitor":
        parts.append(
            box((0, y0 / 2 + 0.05, th / 2 + 0.03), (0.06, y0 + 0.1, 0.03), "case")
        )
        parts.append(box((0, 0.01, 0.06), (0.24, 0.02, 0.2), "case"))
    else:
        parts.append(
            box((0, y0 + H / 2, th / 2 + 0.02), (W * 0.3, H * 0.3, 0.04), "trim")
        )
    return parts


_BUILDERS = {
    "aeroplane": _aeroplane, "bicycle": _bicycle, "boat": _boat, "bottle": _bottle,
    "bus": _bus, "car": _car, "chair": _chair, "diningtable": _diningtable,
    "motorbike": _motorbike, "sofa": _sofa, "train": _train, "tvmonitor": _tvmonitor,
}  # fmt: skip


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


assert all(len(P3D_SUBTYPE_NAMES[c]) == n for c, n in P3D_SUBTYPES.items())
