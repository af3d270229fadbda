"""Laplacian edge detection and the floor/obstacle evidence it gives the occupancy map.

``laplacian_edges`` (shared.vision, re-exported here): Gaussian blur (suppresses pixel noise and fine texture) then the
absolute Laplacian, thresholded: 255 on edges, 0 elsewhere (the paper's edge images).

``floor_boundary``: per image column, scanning up from the bottom row, the first edge pixel
that starts a *dense* run (edge density >= ``min_density`` in the ``run_px`` rows above it)
is taken as the base of an obstacle; thin isolated edges (tile grout, plank joints) are
floor texture and are skipped. The pixels below it are free floor. Both are projected onto
the floor in the robot frame with the camera geometry. Heuristic and documented as such:
strongly textured floors can stop a column early (a false obstacle that the occupancy
map's evidence accumulation has to outvote) and a plain obstacle with no inner edges is
found only by its outline.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from shared.robot_model import Intrinsics
from shared.vision import (
    colour_keys,
    laplacian_edges,  # noqa: F401 - re-exported: perception's edge step
)

from .features import pixels_to_robot_floor


def floor_colours(rgb: np.ndarray, rows_px: int = 24, min_frac: float = 0.004) -> np.ndarray:
    """Lookup table (4096,) bool: the coarse colours (4 bits per channel) of the floor, learnt
    from the image's bottom ``rows_px`` rows (the floor just in front of the feet), widened
    by one level per channel so that a lighting gradient across the floor stays "floor"."""
    band = colour_keys(rgb[-rows_px:])
    return _widen(np.bincount(band.ravel(), minlength=4096) >= max(1, min_frac * band.size))


class FloorColours:
    """The floor's colours over the last frames (a decaying histogram of the bottom band):
    one frame's band rarely holds every colour of a patterned floor (a tile's inset, the
    shadow of the table ahead), the walk of the last ~``1 / (1 - decay)`` frames does."""

    def __init__(self, rows_px: int = 24, decay: float = 0.98, min_frac: float = 0.002):
        self.rows_px, self.decay, self.min_frac = rows_px, decay, min_frac
        self._hist = np.zeros(4096)
        self.lut = np.zeros(4096, bool)
        self.frames = 0  # frames learnt from

    @property
    def learnt(self) -> bool:
        """The histogram spans its full memory (~``1 / (1 - decay)`` frames): before that a
        patterned floor's colours are not all in it, and its texture passes as obstacles."""
        return self.frames >= round(1.0 / max(1.0 - self.decay, 1e-9))

    def update(self, rgb: np.ndarray) -> np.ndarray:
        self.frames += 1
        band = colour_keys(rgb[-self.rows_px :])
        self._hist *= self.decay
        self._hist += np.bincount(band.ravel(), minlength=4096)
        self.lut = _widen(self._hist >= self.min_frac * self._hist.sum())
        return self.lut


def _widen(seen: np.ndarray) -> np.ndarray:
    """Each seen colour and its neighbours one level up or down in each channel (no wrap:
    level 15 is not next to level 0)."""
    seen = seen.reshape(16, 16, 16)
    wide = seen.copy()
    wide[1:] |= seen[:-1]
    wide[:-1] |= seen[1:]
    wide[:, 1:] |= seen[:, :-1]
    wide[:, :-1] |= seen[:, 1:]
    wide[:, :, 1:] |= seen[:, :, :-1]
    wide[:, :, :-1] |= seen[:, :, 1:]
    return wide.ravel()


@lru_cache(maxsize=8)
def _ray_grid(h: int, w: int, column_step_px: int, run_px: int) -> np.ndarray:
    """Pixel centres (column-major: column, then rows from the bottom up) whose floor points
    bound the free rays; the same for every frame of one image size (read-only)."""
    cols = np.arange(column_step_px // 2, w, column_step_px) + 0.5
    rows = np.arange(h - 1, -1, -run_px) + 0.5
    grid = np.stack(np.meshgrid(cols, rows, indexing="ij"), -1).reshape(-1, 2)
    grid.flags.writeable = False
    return grid


def floor_boundary(
    edges: np.ndarray,
    head_yaw: float,
    head_pitch: float,
    intr: Intrinsics,
    column_step_px: int = 4,
    run_px: int = 16,
    min_density: float = 0.5,
    max_range_m: float = 3.0,
    image: np.ndarray | None = None,
    min_not_floor: float = 0.7,
    floor: FloorColours | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(obstacle points (M, 2), free-ray ends (K, 2)) in the robot frame, metres.

    Obstacle points: the first obstacle base per sampled column, within ``max_range_m``.
    Free-ray ends: where each sampled column's free floor ends (the obstacle, or the range
    limit / horizon when nothing was found), so that the map can clear the cells in between.

    Without ``image``: an obstacle base is an edge pixel starting a dense run of edges (see the
    module docstring). With the RGB ``image``: it is an edge pixel (+-1 row) with at least
    ``min_not_floor`` of the ``run_px`` pixels above it *not* floor-coloured
    (``floor``'s colours, updated with this image, else :func:`floor_colours` of this image
    alone). That rejects floor texture however dense its edges (tile grout,
    inset squares, plank joints: they are floor-coloured above and below) and accepts plain
    obstacles whose faces have no inner edges. An obstacle of the floor's colours is missed."""
    h, w = edges.shape
    c0 = column_step_px // 2
    cols = np.arange(c0, w, column_step_px)
    e = (edges[:, c0::column_step_px] > 0).astype(np.float32)  # a strided view, not a gather
    top = np.clip(np.arange(h) - run_px + 1, 0, None)
    if image is None:
        # density of edges in the run_px rows above each pixel (inclusive), via a cumulative sum
        cs = np.vstack([np.zeros((1, len(cols)), np.float32), np.cumsum(e, axis=0)])
        density = (cs[np.arange(h) + 1] - cs[top]) / run_px
        hit = (e > 0) & (density >= min_density)
    else:
        lut = floor.update(image) if floor is not None else floor_colours(image)
        other = (~lut[colour_keys(image[:, c0::column_step_px])]).astype(np.float32)
        cs = np.vstack([np.zeros((1, len(cols)), np.float32), np.cumsum(other, axis=0)])
        above = (cs[1:] - cs[top]) / np.maximum(1, np.arange(h) + 1 - top)[:, None]
        is_edge = e > 0
        near_edge = is_edge.copy()
        near_edge[1:] |= is_edge[:-1]
        near_edge[:-1] |= is_edge[1:]
        hit = near_edge & (above >= min_not_floor)
        hit[:run_px] = False
    # scan up from the bottom: the last True index along rows is the lowest obstacle pixel
    rev = hit[::-1]
    any_hit = rev.any(axis=0)
    v_obst = h - 1 - np.argmax(rev, axis=0)
    uv = np.stack([cols + 0.5, v_obst + 0.5], axis=1).astype(float)
    pts, ok = pixels_to_robot_floor(uv, head_yaw, head_pitch, intr)
    rng = np.hypot(pts[:, 0], pts[:, 1])
    obst = any_hit & ok & (rng <= max_range_m)
    # free rays: to the obstacle, else to the farthest visible floor point within range
    n_rows = len(range(h - 1, -1, -run_px))
    gp, gok = pixels_to_robot_floor(
        _ray_grid(h, w, column_step_px, run_px), head_yaw, head_pitch, intr
    )
    gr = np.where(gok, np.hypot(gp[:, 0], gp[:, 1]), np.inf)
    gr = np.where(gr <= max_range_m, gr, -1.0).reshape(len(cols), n_rows)
    best = np.argmax(gr, axis=1)
    far = gp.reshape(len(cols), n_rows, 2)[np.arange(len(cols)), best]
    far[gr[np.arange(len(cols)), best] < 0] = np.nan
    free = np.where(obst[:, None], pts, far)
    free = free[~np.isnan(free[:, 0])]
    return pts[obst], free
