"""Vehicles: car, bus and train, with wheel pairs either side of x = 0."""

from __future__ import annotations

from pipeline.data.synth.parts import Part, box, cylinder, loft, pair_x, torus
from pipeline.data.synth.shapes.common import (
    _R,
    P3D_SUBTYPE_NAMES,
    _chamfer_rect,
    _circle,
    _st,
    _trapezoid,
)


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


BUILDERS = {"car": _car, "bus": _bus, "train": _train}
