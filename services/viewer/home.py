"""The home's drawable geometry from a scenario, shared by the Rerun recording and the
matplotlib report: wall segments, furniture footprints (where they actually stand) and rooms."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.scenario import Scenario


@dataclass(frozen=True)
class HomeGeometry:
    walls: list[np.ndarray]  # (2, 2) start/end per wall, metres
    wall_widths_m: list[float]
    furniture: list[np.ndarray]  # (5, 2) closed footprint per piece
    furniture_labels: list[str]
    rooms: list[tuple[str, tuple[float, float, float, float]]]  # (name or "", rectangle)
    doors: list[tuple[str, tuple[float, float]]]

    def bounds(self, margin_m: float = 0.3) -> tuple[float, float, float, float]:
        pts = (
            np.concatenate(self.walls + self.furniture)
            if self.walls or self.furniture
            else np.zeros((1, 2))
        )
        for _, (x0, y0, x1, y1) in self.rooms:
            pts = np.vstack([pts, [[x0, y0], [x1, y1]]])
        lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def home_geometry(scenario: Scenario) -> HomeGeometry:
    walls = [np.array([w.start_m, w.end_m], dtype=float) for w in scenario.walls]
    furniture, labels = [], []
    for f in scenario.furniture:
        fp = np.array(f.footprint(), dtype=float)
        furniture.append(np.vstack([fp, fp[:1]]))
        labels.append(f.name)
    return HomeGeometry(
        walls=walls,
        wall_widths_m=[w.thickness_m for w in scenario.walls],
        furniture=furniture,
        furniture_labels=labels,
        # One entry per floor rectangle (an L-shaped room has two; the name labels the first).
        rooms=[
            (r.name if k == 0 else "", rect)
            for r in scenario.rooms
            for k, rect in enumerate(r.rects)
        ],
        doors=[(d.name, d.center_m) for d in scenario.doors],
    )
