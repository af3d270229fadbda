"""TeammateMask.boxes, projecting every rim point in one product, gives exactly the boxes of
the former point-by-point projection (shared.robot_model.project_world_point)."""

from __future__ import annotations

import math

import numpy as np

from services.robot_agent.perception.teammates import TeammateMask
from shared.robot_model import project_world_point
from tests.support.synthetic import default_intrinsics


def reference_boxes(m: TeammateMask, t_s, pose, head_yaw, head_pitch, intr):
    out = {}
    ang = np.linspace(0.0, 2.0 * math.pi, m.cfg.ring_points, endpoint=False)
    for rid, ((cx, cy), r) in m.discs(t_s).items():
        uv = []
        for z in (0.0, m.geom.height_m):
            for a in ang:
                p = np.array([cx + r * math.cos(a), cy + r * math.sin(a), z])
                u, v, depth = project_world_point(p, pose, head_yaw, head_pitch, intr, m.geom)
                if depth > 0.05:
                    uv.append((u, v))
        if len(uv) < 2:
            continue
        a = np.asarray(uv)
        x0, y0 = max(a[:, 0].min(), 0.0), max(a[:, 1].min(), 0.0)
        x1, y1 = min(a[:, 0].max(), intr.width - 1.0), min(a[:, 1].max(), intr.height - 1.0)
        if x1 <= x0 or y1 <= y0:
            continue
        out[rid] = (int(x0), int(y0), int(math.ceil(x1 - x0)), int(math.ceil(y1 - y0)))
    return out


def test_boxes_equal_the_point_by_point_projection():
    rng = np.random.default_rng(2)
    seen = 0
    for w, h in ((320, 240), (160, 120)):
        intr = default_intrinsics(w, h)
        for k in range(300):
            m = TeammateMask("nao1")
            for j in range(2, 9):
                c = rng.uniform(0.0, 0.01)
                m.update(f"nao{j}", 1.0, *rng.uniform(-1.0, 4.0, 2), [c, 0.0, 0.0, c])
            pose = (*rng.uniform(0.0, 3.0, 2), rng.uniform(-math.pi, math.pi))
            yaw, pitch = rng.uniform(-1.0, 1.0), rng.uniform(-0.3, 0.6)
            t = 1.0 + (k % 4) * 0.5
            got = m.boxes(t, pose, yaw, pitch, intr)
            ref = reference_boxes(m, t, pose, yaw, pitch, intr)
            assert got == ref
            seen += len(got)
    assert seen > 300  # teammates in view, partly clipped, were compared
