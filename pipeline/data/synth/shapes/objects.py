"""Objects: bottle and tvmonitor."""

from __future__ import annotations

import numpy as np

from pipeline.data.synth.parts import Part, box, lathe, loft, rot_x, torus
from pipeline.data.synth.shapes.common import _R, P3D_SUBTYPE_NAMES, _chamfer_rect, _st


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


BUILDERS = {"bottle": _bottle, "tvmonitor": _tvmonitor}
