"""Render helper processes: part of the robots' head cameras rendered in parallel with the sim.

At a camera tick the sim renders every robot's image in turn while the agents wait for theirs;
on 2 cores the first robots' agents already work meanwhile, but the last one starts only after
all renders. A helper holds its own copy of the world (the same build_world call, so the same
model), gets the tick's state (qpos, mocap, the fire's flame materials) over a pipe, computes
the same kinematics and renders its robots with the same HeadCameras code: the same pixels as
the sim's own render (tested), ready while the sim renders the others.

Images come back through a memory-mapped file, one slot per robot, unlinked once both sides
have it open (nothing to clean up after a crash); the pipe carries only the state and a byte
per finished image. A helper that dies or stops answering is dropped and the sim renders its
robots itself: a crash costs speed, never a frame.
"""

from __future__ import annotations

import logging
import mmap
import multiprocessing as mp
import os
import signal
import tempfile
from multiprocessing.connection import Connection
from pathlib import Path

import mujoco
import numpy as np

from services.sim.config import SimConfig
from shared.robot_model import NaoGeometry
from shared.scenario import Scenario

log = logging.getLogger("nao_home.sim.render")

READY_TIMEOUT_S = 60.0  # a helper builds the world and a GL context before it answers
FRAME_TIMEOUT_S = 10.0  # no image for this long: the helper is treated as dead


def _slot_file(nbytes: int) -> Path:
    shm = Path("/dev/shm")
    fd, name = tempfile.mkstemp(prefix="nao-home-render-", dir=shm if shm.is_dir() else None)
    os.ftruncate(fd, nbytes)
    os.close(fd)
    return Path(name)


def _serve(
    conn: Connection,
    slot_path: str,
    scenario: Scenario,
    ids: list[str],
    cfg: SimConfig,
    geom: NaoGeometry,
    mine: list[str],
) -> None:
    """The helper's loop: state in, images of ``mine`` out, until the pipe closes."""
    # A stop signal to the sim's process group is the sim's to handle: it may still render a
    # final tick. The helper ends when the sim closes the pipe (or dies: end of file).
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from services.sim.camera import HeadCameras
    from services.sim.world import build_world

    world = build_world(
        scenario,
        ids,
        cfg.width_px,
        cfg.height_px,
        cfg.physics_timestep_s,
        cfg.fire_flicker_frames,
        geom,
    )
    m = world.model
    d = mujoco.MjData(m)
    cams = HeadCameras(world, ids, cfg, d)
    shape = (len(mine), cfg.height_px, cfg.width_px, 3)
    with open(slot_path, "r+b") as f:
        buf = mmap.mmap(f.fileno(), int(np.prod(shape)))
    slots = np.ndarray(shape, np.uint8, buf)
    fire = np.asarray(world.fire_geoms, dtype=int)
    conn.send_bytes(b"ready")
    nq, nm = m.nq, m.nmocap
    while True:
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            break
        state = np.frombuffer(msg, np.float64)
        d.qpos[:] = state[:nq]
        d.mocap_pos[:] = state[nq : nq + 3 * nm].reshape(nm, 3)
        d.mocap_quat[:] = state[nq + 3 * nm : nq + 7 * nm].reshape(nm, 4)
        m.geom_matid[fire] = state[nq + 7 * nm :].astype(np.int32)
        # What Simulation.begin_sense computes before its renders.
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        for i, rid in enumerate(mine):
            cam = world.robots[rid].camera
            slots[i] = cams.draw(d, cam, cams.outside_view(d, cam))
            conn.send_bytes(bytes([i]))
    cams.close()


class _Helper:
    def __init__(self, ctx, args: tuple, mine: list[str], shape: tuple[int, ...]):
        self.mine = mine
        self.path = _slot_file(int(np.prod(shape)))
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve, args=(child, str(self.path), *args, mine), daemon=True
        )
        self.proc.start()
        child.close()
        with open(self.path, "r+b") as f:
            self._buf = mmap.mmap(f.fileno(), int(np.prod(shape)))
        self.slots = np.ndarray(shape, np.uint8, self._buf)
        self.alive = True
        self.done = 0  # images of the current request already announced

    def close(self) -> None:
        self.path.unlink(missing_ok=True)
        self.conn.close()
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)


class RenderPool:
    """``helpers`` processes; each renders a share of ``ids`` (the sim keeps the first)."""

    def __init__(
        self,
        scenario: Scenario,
        ids: list[str],
        cfg: SimConfig,
        geom: NaoGeometry,
        helpers: int,
    ):
        ctx = mp.get_context("spawn")  # never fork a process that may hold a GL context
        parts = [list(p) for p in np.array_split(np.array(ids, dtype=object), helpers + 1)]
        self.local = parts[0]
        shape = (cfg.height_px, cfg.width_px, 3)
        self._helpers = [
            _Helper(ctx, (scenario, list(ids), cfg, geom), p, (len(p), *shape))
            for p in parts[1:]
            if p
        ]
        self._owner = {rid: h for h in self._helpers for rid in h.mine}
        self.dropped = 0

    @property
    def helpers(self) -> int:
        return len(self._helpers)

    def wait_ready(self) -> None:
        for h in self._helpers:
            if not self._recv(h, READY_TIMEOUT_S):
                continue
            h.path.unlink(missing_ok=True)  # both sides have it mapped

    def owns(self, rid: str) -> bool:
        h = self._owner.get(rid)
        return h is not None and h.alive

    def submit(self, model: mujoco.MjModel, data: mujoco.MjData, fire_geoms) -> None:
        """Start this tick's renders: the state the helpers rebuild the scene from."""
        state = np.concatenate(
            [
                data.qpos,
                data.mocap_pos.ravel(),
                data.mocap_quat.ravel(),
                model.geom_matid[np.asarray(fire_geoms, dtype=int)].astype(np.float64),
            ]
        ).tobytes()
        for h in self._helpers:
            if h.alive:
                h.done = 0
                try:
                    h.conn.send_bytes(state)
                except OSError:
                    self._drop(h, "its pipe is closed")

    def image(self, rid: str) -> np.ndarray | None:
        """Robot ``rid``'s image of the submitted state (a copy), or None if its helper died."""
        h = self._owner[rid]
        i = h.mine.index(rid)
        while h.alive and h.done <= i:
            if self._recv(h, FRAME_TIMEOUT_S) is not None:
                h.done += 1
        return h.slots[i].copy() if h.alive else None

    def _recv(self, h: _Helper, timeout_s: float) -> bytes | None:
        try:
            if h.conn.poll(timeout_s):
                return h.conn.recv_bytes()
            self._drop(h, f"no answer in {timeout_s:.0f} s")
        except (EOFError, OSError):
            self._drop(h, f"it exited ({h.proc.exitcode})")
        return None

    def _drop(self, h: _Helper, why: str) -> None:
        h.alive = False
        self.dropped += 1
        log.warning("render helper for %s dropped (%s): the sim renders them", h.mine, why)
        h.proc.kill()

    def close(self) -> None:
        for h in self._helpers:
            h.close()
