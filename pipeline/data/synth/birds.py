"""The procedural bird family for the CUB-like rows.

A bird is a body, belly, neck, head, beak, eyes, tail (with two outer streamers),
wings, legs and feet; every bird has the same parts (one topology, so any birds
can be rendered together), and the 14 CUB ``has_shape`` types differ in the
distributions of ~20 continuous parameters (:data:`BIRD_TYPES`). Each instance
draws its parameters around its type's means (10-15 % spread) and, one time in
five, blends 15-35 % toward another type, so instances vary continuously while
falling into the 14 types. Some instances spread their wings (most often
hummingbirds, swallows, gulls and hawks).

Built in a y-up frame with the head toward -z and the feet on y = 0, then turned
into the canonical y-down frame like :mod:`pipeline.data.synth.shapes`.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.data.schema import CUB_SHAPE_TYPES
from pipeline.data.synth.parts import (
    Y_DOWN,
    Part,
    _frame_z_to,
    cylinder,
    ellipsoid,
    extrude,
    loft,
    normalise_parts,
    pair_x,
    rot_x,
    rot_z,
)

PARAM_NAMES = (
    "bl", "bw", "bh", "pitch", "nl", "na", "hr", "bkl", "bkr", "droop", "flat", "hook",
    "tl", "tw", "tail_pitch", "fork", "wl", "ll", "leg_r", "webbed", "spread",
)  # fmt: skip

# Means per type, in PARAM_NAMES order: body semi-axes (length, width, height), body
# pitch (deg, head up), neck length and angle from vertical (deg), head radius, beak
# length / base radius / droop (deg) / width factor / hook, tail length / width /
# pitch (deg, relative to the horizontal, down < 0), fork (streamer length factor),
# wing length, leg length / radius, webbed feet (0/1), probability of spread wings.
BIRD_TYPES: dict[str, tuple[float, ...]] = {
    "upright-perching-water-like": (.55, .22, .25, 45, .35, 20, .13, .30, .045, 5, 1.0, .3, .35, .15, -40, 0, .70, .15, .030, 1, .10),
    "chicken-like-marsh": (.45, .22, .27, 5, .15, 30, .13, .13, .045, 10, 1.0, 0, .15, .12, 25, 0, .55, .40, .030, 0, .05),
    "long-legged-like": (.45, .17, .20, 10, .55, 15, .10, .40, .035, 3, 1.0, 0, .15, .12, -10, 0, .70, 1.0, .020, 0, .10),
    "duck-like": (.55, .30, .25, -5, .20, 25, .14, .20, .050, -5, 1.8, 0, .15, .18, 20, 0, .60, .12, .030, 1, .08),
    "owl-like": (.40, .30, .35, 65, .02, 0, .24, .06, .040, 40, 1.0, .8, .20, .20, -60, 0, .60, .10, .040, 0, .10),
    "gull-like": (.50, .22, .22, 5, .12, 35, .12, .20, .040, 3, 1.0, .3, .18, .15, 5, 0, 1.0, .30, .025, 1, .25),
    "hummingbird-like": (.35, .14, .15, 30, .05, 20, .10, .35, .015, 5, 1.0, 0, .20, .10, -10, 0, .60, .06, .012, 0, .40),
    "pigeon-like": (.50, .26, .28, 15, .10, 25, .12, .08, .030, 10, 1.0, 0, .25, .16, -5, 0, .65, .18, .025, 0, .10),
    "tree-clinging-like": (.45, .18, .20, 70, .05, 30, .13, .20, .040, 0, 1.0, 0, .30, .10, -75, 0, .60, .12, .020, 0, .05),
    "hawk-like": (.50, .25, .28, 45, .05, 30, .14, .10, .045, 30, 1.0, 1.0, .30, .16, -35, 0, .80, .20, .035, 0, .25),
    "sandpiper-like": (.40, .18, .20, 0, .08, 40, .10, .30, .020, 8, 1.0, 0, .14, .10, 5, 0, .65, .40, .015, 0, .08),
    "upland-ground-like": (.50, .30, .32, 5, .08, 30, .13, .08, .040, 15, 1.0, .2, .15, .15, 20, 0, .55, .20, .030, 0, .05),
    "swallow-like": (.40, .15, .15, 10, .04, 30, .10, .05, .030, 5, 1.0, 0, .35, .12, 0, 1, 1.10, .08, .012, 0, .30),
    "perching-like": (.40, .20, .22, 25, .04, 30, .13, .09, .040, 5, 1.0, 0, .30, .12, -15, 0, .60, .22, .015, 0, .08),
}  # fmt: skip

# Colour schemes per type: (h, s, v) means for plumage, belly, head, wing, beak, leg.
_SCHEMES: dict[str, list[tuple]] = {
    "upright-perching-water-like": [((0.6, 0.1, 0.12), (0.6, 0.1, 0.2), (0.6, 0.1, 0.15), (0.6, 0.1, 0.1), (0.12, 0.6, 0.7), (0, 0, 0.15))],
    "chicken-like-marsh": [((0.6, 0.15, 0.2), (0.6, 0.1, 0.3), (0.6, 0.1, 0.15), (0.08, 0.4, 0.3), (0.0, 0.8, 0.8), (0.2, 0.6, 0.6)),
                           ((0.08, 0.5, 0.4), (0.1, 0.3, 0.7), (0.08, 0.4, 0.4), (0.08, 0.5, 0.3), (0.1, 0.6, 0.7), (0.1, 0.4, 0.5))],
    "long-legged-like": [((0, 0, 0.92), (0, 0, 0.95), (0, 0, 0.92), (0, 0, 0.85), (0.13, 0.8, 0.85), (0, 0, 0.15)),
                         ((0.6, 0.15, 0.6), (0, 0, 0.85), (0.6, 0.1, 0.6), (0.6, 0.15, 0.5), (0.12, 0.7, 0.7), (0.12, 0.5, 0.5)),
                         ((0.95, 0.45, 0.95), (0.95, 0.4, 0.95), (0.95, 0.4, 0.95), (0.95, 0.6, 0.85), (0, 0, 0.15), (0.95, 0.5, 0.8))],
    "duck-like": [((0.08, 0.45, 0.5), (0.08, 0.3, 0.7), (0.38, 0.8, 0.4), (0.6, 0.2, 0.5), (0.14, 0.8, 0.85), (0.07, 0.9, 0.9)),
                  ((0.08, 0.5, 0.45), (0.08, 0.4, 0.55), (0.08, 0.5, 0.4), (0.08, 0.5, 0.35), (0.1, 0.6, 0.5), (0.07, 0.8, 0.8)),
                  ((0, 0, 0.95), (0, 0, 0.95), (0, 0, 0.95), (0, 0, 0.9), (0.08, 0.9, 0.95), (0.08, 0.9, 0.9))],
    "owl-like": [((0.08, 0.5, 0.4), (0.1, 0.3, 0.75), (0.08, 0.5, 0.45), (0.08, 0.55, 0.35), (0.1, 0.2, 0.3), (0.1, 0.3, 0.6)),
                 ((0, 0, 0.9), (0, 0, 0.95), (0, 0, 0.92), (0.1, 0.1, 0.8), (0, 0, 0.2), (0, 0, 0.8))],
    "gull-like": [((0, 0, 0.95), (0, 0, 0.97), (0, 0, 0.97), (0.6, 0.08, 0.6), (0.14, 0.85, 0.9), (0.97, 0.35, 0.85)),
                  ((0, 0, 0.9), (0, 0, 0.95), (0, 0, 0.95), (0.6, 0.05, 0.25), (0.14, 0.85, 0.9), (0.14, 0.7, 0.8))],
    "hummingbird-like": [((0.35, 0.7, 0.5), (0, 0, 0.85), (0.35, 0.8, 0.5), (0.35, 0.5, 0.35), (0, 0, 0.1), (0, 0, 0.1)),
                         ((0.35, 0.7, 0.5), (0.35, 0.3, 0.7), (0.95, 0.8, 0.6), (0.3, 0.5, 0.3), (0, 0, 0.1), (0, 0, 0.1))],
    "pigeon-like": [((0.62, 0.12, 0.55), (0.62, 0.1, 0.6), (0.45, 0.4, 0.45), (0.62, 0.1, 0.5), (0, 0, 0.2), (0.97, 0.5, 0.7)),
                    ((0.08, 0.3, 0.6), (0.08, 0.3, 0.75), (0.08, 0.25, 0.6), (0.08, 0.35, 0.5), (0, 0, 0.2), (0.97, 0.5, 0.7))],
    "tree-clinging-like": [((0, 0, 0.12), (0, 0, 0.92), (0.0, 0.9, 0.75), (0, 0, 0.1), (0, 0, 0.25), (0, 0, 0.3)),
                           ((0.6, 0.3, 0.55), (0.08, 0.4, 0.8), (0, 0, 0.15), (0.6, 0.3, 0.5), (0, 0, 0.2), (0, 0, 0.3))],
    "hawk-like": [((0.07, 0.6, 0.35), (0.1, 0.25, 0.85), (0.07, 0.5, 0.4), (0.07, 0.6, 0.3), (0.13, 0.7, 0.8), (0.13, 0.8, 0.85)),
                  ((0.07, 0.4, 0.25), (0, 0, 0.9), (0, 0, 0.95), (0.07, 0.5, 0.25), (0.13, 0.8, 0.85), (0.13, 0.8, 0.85))],
    "sandpiper-like": [((0.08, 0.35, 0.55), (0, 0, 0.93), (0.08, 0.35, 0.55), (0.08, 0.4, 0.45), (0, 0, 0.15), (0.15, 0.4, 0.4))],
    "upland-ground-like": [((0.07, 0.55, 0.45), (0.08, 0.4, 0.6), (0.07, 0.5, 0.4), (0.07, 0.6, 0.35), (0.1, 0.2, 0.35), (0.08, 0.3, 0.5)),
                           ((0.6, 0.1, 0.5), (0.08, 0.4, 0.65), (0.6, 0.2, 0.35), (0.07, 0.4, 0.4), (0, 0, 0.2), (0.08, 0.3, 0.5))],
    "swallow-like": [((0.63, 0.7, 0.35), (0.08, 0.5, 0.85), (0.63, 0.7, 0.3), (0.63, 0.6, 0.25), (0, 0, 0.1), (0, 0, 0.15)),
                     ((0, 0, 0.15), (0, 0, 0.95), (0, 0, 0.12), (0, 0, 0.1), (0, 0, 0.1), (0, 0, 0.2))],
    "perching-like": [((0.08, 0.5, 0.5), (0.1, 0.25, 0.8), (0.08, 0.5, 0.45), (0.08, 0.55, 0.4), (0.1, 0.3, 0.35), (0.1, 0.3, 0.5)),
                      ((0.15, 0.9, 0.9), (0.15, 0.8, 0.95), (0, 0, 0.12), (0, 0, 0.15), (0.1, 0.5, 0.6), (0.1, 0.3, 0.5)),
                      ((0.0, 0.85, 0.75), (0.0, 0.8, 0.75), (0.0, 0.85, 0.75), (0, 0, 0.2), (0.08, 0.9, 0.9), (0.1, 0.3, 0.4)),
                      ((0.6, 0.8, 0.75), (0, 0, 0.9), (0.6, 0.8, 0.75), (0.6, 0.7, 0.55), (0, 0, 0.2), (0, 0, 0.3))],
}  # fmt: skip


def bird_params(shape_type: int, rng: np.random.Generator) -> dict[str, float]:
    """Continuous parameters of one bird of a type (see :data:`BIRD_TYPES`)."""
    names = CUB_SHAPE_TYPES
    mean = np.array(BIRD_TYPES[names[shape_type]], dtype=np.float64)
    if rng.random() < 0.2:
        other = np.array(
            BIRD_TYPES[names[int(rng.integers(len(names)))]], dtype=np.float64
        )
        w = rng.uniform(0.15, 0.35)
        mean = (1 - w) * mean + w * other
    spread = np.full(len(mean), 0.12)
    angles = [PARAM_NAMES.index(k) for k in ("pitch", "na", "droop", "tail_pitch")]
    p = mean * (1 + rng.normal(0, 1, len(mean)) * spread)
    p[angles] = mean[angles] + rng.normal(0, 6, len(angles))
    out = dict(zip(PARAM_NAMES, p.tolist()))
    out["webbed"] = float(mean[PARAM_NAMES.index("webbed")] > 0.5)
    out["spread"] = float(rng.random() < mean[PARAM_NAMES.index("spread")])
    out["fork"] = float(mean[PARAM_NAMES.index("fork")])
    out["owl"] = float(names[shape_type] == "owl-like")
    return out


def build_bird(shape_type: int, rng: np.random.Generator) -> list[Part]:
    """Parts of one random bird of a CUB ``has_shape`` type.

    Args:
        shape_type: index into ``schema.CUB_SHAPE_TYPES``.
        rng: the instance's generator.

    Returns:
        Closed parts in the canonical frame (y down, head toward -z, symmetric in
        x), normalised: bbox centred, largest side 0.9.
    """
    if not 0 <= shape_type < len(CUB_SHAPE_TYPES):
        raise ValueError(
            f"shape_type must be in [0, {len(CUB_SHAPE_TYPES)}), got {shape_type}"
        )
    p = bird_params(shape_type, rng)
    rad = math.radians
    bl, bw, bh = p["bl"], p["bw"], p["bh"]
    Rp = rot_x(rad(p["pitch"]))  # head up for positive pitch (front is -z)
    ll = max(p["ll"], 0.03)
    c = np.array([0.0, ll + 0.8 * bh, 0.0])
    parts: list[Part] = []
    parts.append(ellipsoid(c, (bw, bh, bl), "plumage", R=Rp, subdiv=2))
    parts.append(
        ellipsoid(
            c + Rp @ np.array([0, -0.25 * bh, -0.2 * bl]),
            (0.9 * bw, 0.8 * bh, 0.75 * bl),
            "belly",
            R=Rp,
            subdiv=2,
        )
    )
    # neck and head
    ns = c + Rp @ np.array([0.0, 0.45 * bh, -0.7 * bl])
    na = rad(p["na"])
    ndir = np.array([0.0, math.cos(na), -math.sin(na)])
    hr = p["hr"]
    hc = ns + ndir * (max(p["nl"], 0.01) + 0.5 * hr)
    parts.append(
        cylinder(
            ns - ndir * 0.05,
            hc,
            0.55 * hr + 0.2 * bw * (p["nl"] < 0.1),
            "head",
            sections=10,
        )
    )
    parts.append(
        ellipsoid(
            hc, (hr, hr * (1.0 if p["owl"] < 0.5 else 0.9), hr * 1.05), "head", subdiv=2
        )
    )
    # beak: a tapered loft from the head front, drooping and optionally hooked
    droop = rad(p["droop"])
    bdir = np.array([0.0, -math.sin(droop), -math.cos(droop)])
    base = hc + np.array([0.0, -0.1 * hr, 0.0]) + bdir * 0.75 * hr
    bkl, bkr, flat, hook = max(p["bkl"], 0.02), p["bkr"], p["flat"], p["hook"]
    circle = np.stack([np.cos(t := 2 * np.pi * (np.arange(8) + 0.5) / 8), np.sin(t)], 1)
    st = [
        (0.0, bkr * flat, bkr, 0.0, 0.0),
        (0.55 * bkl, 0.7 * bkr * flat, 0.6 * bkr, 0.0, -0.1 * hook * bkr),
        (bkl, 0.2 * bkr * flat + 0.003, 0.15 * bkr + 0.003, 0.0, -hook * bkr * 1.2),
    ]
    # the loft's local v is the frame's y image: choose the frame so local +v is up
    Rb = _frame_z_to(bdir)
    if (Rb @ np.array([0.0, 1.0, 0.0]))[1] < 0:
        Rb = Rb @ rot_z(math.pi)
    parts.append(loft(circle, st, "beak", axis="z").moved(Rb, base))
    # eyes
    if p["owl"] > 0.5:
        parts += pair_x(
            ellipsoid(
                hc + np.array([0.42 * hr, 0.1 * hr, -0.82 * hr]),
                (0.28 * hr, 0.28 * hr, 0.12 * hr),
                "eye",
                subdiv=1,
            )
        )
    else:
        parts += pair_x(
            ellipsoid(
                hc + np.array([0.72 * hr, 0.2 * hr, -0.45 * hr]),
                (0.14 * hr, 0.17 * hr, 0.17 * hr),
                "eye",
                subdiv=1,
            )
        )
    # tail: a fan in the body's back plane plus two outer streamers (forked tails)
    tb = c + Rp @ np.array([0.0, 0.15 * bh, 0.8 * bl])
    tl, tw = max(p["tl"], 0.03), p["tw"]
    Rt = rot_x(rad(p["tail_pitch"]))  # about x: + lifts the tail end (+z) upward
    fan = np.array([(-0.35 * tw, 0.0), (0.35 * tw, 0.0), (tw, tl), (-tw, tl)])
    parts.append(
        extrude(fan, 0.025, "tail", axis="y").moved(
            rot_x(-rad(p["tail_pitch"])) @ np.eye(3), tb
        )
    )
    stream = tl * (0.9 + 1.2 * p["fork"])
    s0 = np.array([0.45 * tw, 0.0, 0.2 * tl])
    s1 = np.array([0.8 * tw, 0.0, stream])
    Rtt = rot_x(-rad(p["tail_pitch"]))
    parts += pair_x(
        cylinder(tb + Rtt @ s0, tb + Rtt @ s1, 0.02, "tail", sections=6, radius2=0.012)
    )
    del Rt
    # wings: folded along the body, or spread
    wl = p["wl"]
    if p["spread"] > 0.5:
        span = 1.6 * wl
        wc = c + np.array([bw + 0.45 * span, 0.25 * bh, -0.05 * bl])
        parts += pair_x(
            ellipsoid(
                wc, (0.5 * span, 0.03, 0.28 * wl), "wing", R=rot_z(rad(12)), subdiv=2
            )
        )
    else:
        wc = (
            c
            + Rp @ np.array([0.0, 0.15 * bh, 0.1 * bl])
            + Rp @ np.array([0, 0, 0.45 * wl - 0.3 * bl])
        )
        Rw = Rp @ rot_x(rad(-8))
        parts += pair_x(
            ellipsoid(
                wc + np.array([0.78 * bw, 0.0, 0.0]),
                (0.3 * bw, 0.62 * bh, 0.6 * wl),
                "wing",
                R=Rw,
                subdiv=2,
            )
        )
    # legs and feet
    hip_y = c[1] - 0.55 * bh
    lx = 0.35 * bw
    lz = 0.05 * bl
    leg_r = max(p["leg_r"], 0.008)
    parts += pair_x(
        cylinder((lx, hip_y, lz), (lx, 0.015, lz), leg_r, "leg", sections=6)
    )
    parts += pair_x(
        cylinder(
            (lx, hip_y + 0.15 * bh, lz),
            (lx, hip_y - 0.15 * ll, lz),
            2.2 * leg_r + 0.02,
            "plumage",
            sections=8,
        )
    )
    fl = 0.12 + 0.08 * p["webbed"] + 0.1 * min(ll, 1.0)
    fw = 0.04 + 0.05 * p["webbed"]
    foot = np.array([(lx - fw, lz - fl), (lx, lz + 0.03), (lx + fw, lz - fl)])
    parts += pair_x(extrude(foot, 0.02, "leg", axis="y", offset=0.01))
    return normalise_parts([q.moved(Y_DOWN) for q in parts])


def bird_colours(
    shape_type: int, slots: tuple[str, ...], rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Colours of a bird's slots from its type's schemes (with jitter).

    Args:
        shape_type: index into ``schema.CUB_SHAPE_TYPES``.
        slots: the slots the mesh uses.
        rng: the instance's appearance generator.

    Returns:
        ``{slot: (3,) float rgb}`` for the slots it knows.
    """
    import colorsys

    schemes = _SCHEMES[CUB_SHAPE_TYPES[shape_type]]
    sch = schemes[int(rng.integers(len(schemes)))]
    if CUB_SHAPE_TYPES[shape_type] == "perching-like" and rng.random() < 0.3:
        h = rng.uniform(0, 1)
        sch = ((h, 0.7, 0.7), (h, 0.4, 0.85), (h, 0.7, 0.6), (h, 0.6, 0.5)) + tuple(
            sch[4:]
        )

    def col(hsv):
        h, s, v = hsv
        return np.array(
            colorsys.hsv_to_rgb(
                (h + rng.normal(0, 0.015)) % 1,
                float(np.clip(s + rng.normal(0, 0.05), 0, 1)),
                float(np.clip(v + rng.normal(0, 0.05), 0, 1)),
            )
        )

    plumage, belly, head, wing, beak, leg = (col(x) for x in sch)
    eye = (
        np.array([0.03, 0.03, 0.03])
        if CUB_SHAPE_TYPES[shape_type] != "owl-like"
        else col((0.13, 0.9, 0.9))
    )
    table = {
        "plumage": plumage,
        "belly": belly,
        "head": head,
        "wing": wing,
        "tail": wing * 0.9,
        "beak": beak,
        "leg": leg,
        "eye": eye,
    }
    return {s: table[s] for s in slots if s in table}
