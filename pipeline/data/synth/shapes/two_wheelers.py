"""Two-wheelers: bicycle and motorbike, with wheels on the mirror plane x = 0."""

from __future__ import annotations

import numpy as np

from pipeline.data.synth.parts import (
    Part,
    box,
    cylinder,
    ellipsoid,
    loft,
    pair_x,
    rot_x,
    torus,
)
from pipeline.data.synth.shapes.common import (
    _R,
    P3D_SUBTYPE_NAMES,
    _chamfer_rect,
    _st,
    _tube,
)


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


BUILDERS = {"bicycle": _bicycle, "motorbike": _motorbike}
