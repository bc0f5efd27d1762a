"""Furniture: chair, diningtable and sofa (four legs: :func:`_legs4`)."""

from __future__ import annotations

import math

import numpy as np

from pipeline.data.synth.parts import (
    Part,
    box,
    cylinder,
    ellipsoid,
    lathe,
    loft,
    pair_x,
    rot_x,
    rot_y,
    torus,
)
from pipeline.data.synth.shapes.common import _R, P3D_SUBTYPE_NAMES, _circle, _tube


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


BUILDERS = {"chair": _chair, "diningtable": _diningtable, "sofa": _sofa}
