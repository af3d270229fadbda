"""A small painter of synthetic camera images with known content, for tests and benchmarks.

Objects are painted where shared.robot_model projects their 3-D outline (the same model the
sim renders with and the agent locates with), so a test knows exactly where each object is.
Not a renderer: flat polygons with simple textures over a noisy wood-like floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from shared.robot_model import NAO, Intrinsics, pixel_to_floor, project_world_point


def default_intrinsics(width: int = 320, height: int = 240) -> Intrinsics:
    return Intrinsics.from_fovy(width, height, NAO.fovy_deg(width, height))


@dataclass(frozen=True)
class Thing:
    kind: str  # "fire" | "red_box" | "bottle" | "bottle_lying" | "plate" | "toy"
    xy: tuple[float, float]
    yaw_rad: float = 0.0


def _circle(cx, cy, r, z, n=24):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full(n, z)], axis=1)


def outline_points(t: Thing) -> np.ndarray:
    """3-D points whose projected convex hull is the object's silhouette."""
    x, y = t.xy
    if t.kind == "plate":
        return _circle(x, y, 0.12, 0.005, 40)
    if t.kind == "bottle":
        return np.vstack([_circle(x, y, 0.035, 0.0), _circle(x, y, 0.035, 0.25)])
    if t.kind == "bottle_lying":
        c, s = math.cos(t.yaw_rad), math.sin(t.yaw_rad)
        pts = []
        for d in np.linspace(-0.12, 0.12, 7):
            for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):
                r = 0.035
                pts.append(
                    (
                        x + d * c - r * math.cos(a) * s,
                        y + d * s + r * math.cos(a) * c,
                        r + r * math.sin(a),
                    )
                )
        return np.array(pts)
    if t.kind == "fire":
        # as the sim draws it: flame sheets 0.4 m wide rising from 6 cm high embers
        return np.vstack([_circle(x, y, 0.18, 0.06), [[x, y, 0.56]]])
    if t.kind in ("red_box", "toy"):
        h = 0.2 if t.kind == "red_box" else 0.12
        r = 0.18 if t.kind == "red_box" else 0.08
        c, s = math.cos(t.yaw_rad), math.sin(t.yaw_rad)
        pts = [
            (x + c * dx - s * dy, y + s * dx + c * dy, z)
            for dx in (-r, r)
            for dy in (-r, r)
            for z in (0.0, h)
        ]
        return np.array(pts)
    raise ValueError(t.kind)


def paint_colour(
    things: list[Thing],
    pose,
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    rng: np.random.Generator,
    rgb: tuple[int, int, int],
) -> np.ndarray:
    """:func:`paint` with every non-fire object in one colour ``rgb`` (catalogue looks)."""
    return paint(things, pose, head_yaw, head_pitch, intr, rng, 0, rgb)


def paint(
    things: list[Thing],
    pose,
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    rng: np.random.Generator,
    flame_phase: int = 0,
    colour: tuple[int, int, int] | None = None,
) -> np.ndarray:
    """An RGB image of ``things`` (farthest first) over a textured floor and a grey wall;
    ``colour`` overrides the objects' classic colours."""
    h, w = intr.height, intr.width
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (150, 100, 60)  # the sim's wood floor colour
    img = np.clip(
        img.astype(np.int16) + rng.normal(0, 6, (h, w, 1)).astype(np.int16), 0, 255
    ).astype(np.uint8)
    # everything above the horizon is a plain grey wall
    for v in range(h):  # rows whose ray misses the floor within 8 m are wall
        p = pixel_to_floor(w / 2, v + 0.5, tuple(pose), head_yaw, head_pitch, intr)
        if p is None or math.dist(p, pose[:2]) > 8.0:
            img[v] = (175, 170, 160)
    order = sorted(things, key=lambda t: -math.dist(t.xy, pose[:2]))
    for t in order:
        pix = []
        for p in outline_points(t):
            u, vv, depth = project_world_point(p, pose, head_yaw, head_pitch, intr)
            if depth > 0.05:
                pix.append((u, vv))
        if len(pix) < 3:
            continue
        hull = cv2.convexHull(np.array(pix, np.float32)).astype(np.int32)
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, [hull], 255)
        sel = mask > 0
        if not sel.any():
            continue
        img[sel] = _texture(t.kind, sel, rng, flame_phase, colour)
    return img


def _texture(
    kind: str, sel: np.ndarray, rng: np.random.Generator, phase: int, colour=None
) -> np.ndarray:
    n = int(sel.sum())
    ys = np.nonzero(sel)[0].astype(np.float32)
    shade = 1.0 - 0.25 * (ys - ys.min()) / max(1.0, float(np.ptp(ys)))  # smooth top-lit shading
    if kind == "plate":
        shade[:] = 1.0  # a flat top facing the light: evenly lit (the sim renders it at V=255)
    if kind == "bottle_lying":
        # A lying cylinder: lit on top, dark on its near, lower side (the sim's lying bottles
        # spread V over 3+ of 16 levels: perception config bottle_box_min_flat_frac).
        shade = 1.0 - 0.5 * (ys - ys.min()) / max(1.0, float(np.ptp(ys)))
    if kind == "fire":
        r = np.random.default_rng(int(rng.integers(1 << 30)) + phase)
        heat = np.clip(r.random(n) ** 0.7, 0, 1)
        hue_deg = 5 + 45 * heat  # red .. yellow
        val = 140 + 115 * heat
        hsv = np.stack([hue_deg / 2, np.full(n, 230), val], axis=1).astype(np.uint8)
        return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0]
    base = {
        "red_box": (200, 25, 30),
        "bottle": (30, 60, 200),
        "bottle_lying": (30, 60, 200),
        "plate": (252, 252, 248),
        "toy": (235, 205, 30),
    }[kind]
    if colour is not None:
        base = colour
    col = np.array(base, np.float32)[None] * shade[:, None] + rng.normal(0, 2.0, (n, 1))
    return np.clip(col, 0, 255).astype(np.uint8)
