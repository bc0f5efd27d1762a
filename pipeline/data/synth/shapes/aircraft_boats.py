"""Aircraft and boats: aeroplane (built around :func:`_wing`), boat (:func:`_hull`)."""

from __future__ import annotations

import numpy as np

from pipeline.data.synth.parts import (
    Part,
    box,
    cylinder,
    ellipsoid,
    extrude,
    loft,
    pair_x,
    rot_z,
)
from pipeline.data.synth.shapes.common import (
    _R,
    P3D_SUBTYPE_NAMES,
    _circle,
    _st,
    _trapezoid,
)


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


BUILDERS = {"aeroplane": _aeroplane, "boat": _boat}
