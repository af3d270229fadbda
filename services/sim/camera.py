"""The robots' head cameras over one MuJoCo model: view-frustum culling and the offscreen
renderer. The simulation renders with it, and so does each render helper process
(services.sim.render_pool) over its own copy of the same model: the same code on the same
state gives the same pixels.
"""

from __future__ import annotations

import math
import os

import mujoco
import numpy as np

from services.sim.config import SimConfig
from services.sim.world import World

CULL_GROUP = 5  # geom group that no camera shows: geoms outside a view go there while it renders


class HeadCameras:
    def __init__(self, world: World, ids: list[str], cfg: SimConfig, data: mujoco.MjData):
        self.world, self.model = world, world.model
        if cfg.render_threads >= 0:
            # Read by llvmpipe when the first GL context of the process is made (below).
            os.environ.setdefault("LP_NUM_THREADS", str(cfg.render_threads))
        self.renderer = mujoco.Renderer(self.model, cfg.height_px, cfg.width_px)
        self.vopt = mujoco.MjvOption()
        self.vopt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0
        self.vopt.geomgroup[CULL_GROUP] = 0
        # View-frustum culling: every rendered geom with a finite bounding sphere (not planes).
        m = self.model
        self.cull_geoms = np.array(
            [
                g
                for g in range(m.ngeom)
                if m.geom_rbound[g] > 0
                and m.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE
                and self.vopt.geomgroup[m.geom_group[g]]
            ],
            dtype=int,
        )
        half_v = math.radians(float(m.cam_fovy[world.robots[ids[0]].camera])) / 2
        half_h = math.atan(math.tan(half_v) * cfg.width_px / cfg.height_px)
        self.frustum = (math.cos(half_h), math.sin(half_h), math.cos(half_v), math.sin(half_v))
        # The first frame of a GL context costs ~10x a normal one (shader set-up): pay it
        # here, not in tick 0 (it would show as realtime jitter and in render_ms).
        self.renderer.update_scene(data, camera=world.robots[ids[0]].camera, scene_option=self.vopt)
        self.renderer.render()

    def outside_view(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        """Ids of the geoms whose bounding sphere lies wholly outside a camera's view frustum
        (behind it or beyond a side plane). Leaving them out of the scene cannot change the
        image (no shadows, no reflections here) and llvmpipe's cost is about linear in what
        it draws: the robots in the other half of the house, the furniture behind."""
        m, cand = self.model, self.cull_geoms
        v = (data.geom_xpos[cand] - data.cam_xpos[camera]) @ data.cam_xmat[camera].reshape(
            3, 3
        )  # camera frame
        x, y, z = v[:, 0], v[:, 1], v[:, 2]  # the camera looks along -z, y up
        r = m.geom_rbound[cand]
        ch, sh, cv, sv = self.frustum
        out = (
            (z > r)
            | (-z * sh - x * ch < -r)
            | (-z * sh + x * ch < -r)
            | (-z * sv - y * cv < -r)
            | (-z * sv + y * cv < -r)
        )
        return cand[out]

    def draw(self, data: mujoco.MjData, camera: int, hidden: np.ndarray) -> np.ndarray:
        """The image (H, W, 3) uint8 of ``camera`` with the ``hidden`` geoms left out."""
        groups = self.model.geom_group[hidden].copy()
        self.model.geom_group[hidden] = CULL_GROUP  # hidden from this one scene update only
        try:
            self.renderer.update_scene(data, camera=camera, scene_option=self.vopt)
        finally:
            self.model.geom_group[hidden] = groups
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()
