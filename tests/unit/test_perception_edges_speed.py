"""The faster edge image and floor boundary (cv2 threshold, strided column views, uint16
colour keys, slice-based colour widening, cached ray grid) give exactly what the former
numpy forms gave, with and without the RGB image, on painted frames."""

from __future__ import annotations

import cv2
import numpy as np

from services.robot_agent.perception.edges import (
    FloorColours,
    floor_boundary,
    laplacian_edges,
)
from services.robot_agent.perception.features import pixels_to_robot_floor
from tests.support.synthetic import Thing, default_intrinsics, paint


def ref_edges(gray, threshold=30, blur_px=5):
    g = cv2.GaussianBlur(gray, (blur_px, blur_px), 0) if blur_px > 1 else gray
    lap = cv2.convertScaleAbs(cv2.Laplacian(g, cv2.CV_16S, ksize=3))
    return np.where(lap >= threshold, 255, 0).astype(np.uint8)


def ref_keys(rgb):
    q = (rgb >> 4).astype(np.int32)
    return (q[..., 0] << 8) | (q[..., 1] << 4) | q[..., 2]


def ref_widen(seen):
    seen = seen.reshape(16, 16, 16)
    wide = seen.copy()
    for axis in range(3):
        for shift in (-1, 1):
            m = np.ones((16, 16, 16), bool)
            idx = [slice(None)] * 3
            idx[axis] = 0 if shift > 0 else 15
            m[tuple(idx)] = False
            wide |= np.roll(seen, shift, axis=axis) & m
    return wide.ravel()


class RefFloor:
    def __init__(self, rows_px=24, decay=0.98, min_frac=0.002):
        self.rows_px, self.decay, self.min_frac = rows_px, decay, min_frac
        self._hist = np.zeros(4096)

    def update(self, rgb):
        band = ref_keys(rgb[-self.rows_px :])
        self._hist *= self.decay
        self._hist += np.bincount(band.ravel(), minlength=4096)
        return ref_widen(self._hist >= self.min_frac * self._hist.sum())


def ref_boundary(
    edges,
    yaw,
    pitch,
    intr,
    image=None,
    floor=None,
    column_step_px=4,
    run_px=16,
    min_density=0.5,
    max_range_m=3.0,
    min_not_floor=0.7,
):
    h, w = edges.shape
    cols = np.arange(column_step_px // 2, w, column_step_px)
    e = (edges[:, cols] > 0).astype(np.float32)
    top = np.clip(np.arange(h) - run_px + 1, 0, None)
    if image is None:
        cs = np.vstack([np.zeros((1, len(cols)), np.float32), np.cumsum(e, axis=0)])
        density = (cs[np.arange(h) + 1] - cs[top]) / run_px
        hit = (e > 0) & (density >= min_density)
    else:
        sub = np.ascontiguousarray(image[:, cols])
        lut = floor.update(image)
        other = (~lut[ref_keys(sub)]).astype(np.float32)
        cs = np.vstack([np.zeros((1, len(cols)), np.float32), np.cumsum(other, axis=0)])
        above = (cs[np.arange(h) + 1] - cs[top]) / np.maximum(1, np.arange(h) + 1 - top)[:, None]
        near = e.copy()
        near[1:] = np.maximum(near[1:], e[:-1])
        near[:-1] = np.maximum(near[:-1], e[1:])
        hit = (near > 0) & (above >= min_not_floor) & (np.arange(h) >= run_px)[:, None]
    rev = hit[::-1]
    any_hit = rev.any(axis=0)
    v_obst = h - 1 - np.argmax(rev, axis=0)
    uv = np.stack([cols + 0.5, v_obst + 0.5], axis=1).astype(float)
    pts, ok = pixels_to_robot_floor(uv, yaw, pitch, intr)
    obst = any_hit & ok & (np.hypot(pts[:, 0], pts[:, 1]) <= max_range_m)
    rows = np.arange(h - 1, -1, -run_px) + 0.5
    grid = np.stack(np.meshgrid(cols + 0.5, rows, indexing="ij"), -1).reshape(-1, 2)
    gp, gok = pixels_to_robot_floor(grid, yaw, pitch, intr)
    gr = np.where(gok, np.hypot(gp[:, 0], gp[:, 1]), np.inf)
    gr = np.where(gr <= max_range_m, gr, -1.0).reshape(len(cols), len(rows))
    best = np.argmax(gr, axis=1)
    far = gp.reshape(len(cols), len(rows), 2)[np.arange(len(cols)), best]
    far[gr[np.arange(len(cols)), best] < 0] = np.nan
    free = np.where(obst[:, None], pts, far)
    return pts[obst], free[~np.isnan(free[:, 0])]


def test_edges_and_boundary_equal_the_former_forms():
    rng = np.random.default_rng(11)
    things = [
        Thing("plate", (2.0, 1.3)),
        Thing("bottle", (1.6, 0.6)),
        Thing("fire", (2.6, 1.4)),
        Thing("red_box", (2.4, 0.4), 0.3),
        Thing("toy", (1.4, 1.0)),
    ]
    n_obst = 0
    for w, h in ((320, 240), (160, 120)):
        intr = default_intrinsics(w, h)
        fast_floor, slow_floor = FloorColours(), RefFloor()
        for k in range(12):
            yaw, pitch = 0.3 * np.sin(k), 0.15 + 0.03 * k
            img = paint(things, (0.6 + 0.05 * k, 1.0, 0.05 * k), yaw, pitch, intr, rng, k)
            gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
            for thr in (30, 1, 0):
                np.testing.assert_array_equal(laplacian_edges(gray, thr), ref_edges(gray, thr))
            edges = laplacian_edges(gray)
            for got, ref in (
                (floor_boundary(edges, yaw, pitch, intr), ref_boundary(edges, yaw, pitch, intr)),
                (
                    floor_boundary(edges, yaw, pitch, intr, image=img, floor=fast_floor),
                    ref_boundary(edges, yaw, pitch, intr, image=img, floor=slow_floor),
                ),
            ):
                np.testing.assert_array_equal(got[0], ref[0])
                np.testing.assert_array_equal(got[1], ref[1])
                n_obst += len(got[0])
            np.testing.assert_array_equal(
                fast_floor.lut,
                ref_widen(slow_floor._hist >= slow_floor.min_frac * slow_floor._hist.sum()),
            )
    assert n_obst > 100  # obstacle bases were found, not only empty results compared
