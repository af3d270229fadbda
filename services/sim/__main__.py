"""Entry point: ``python -m services.sim`` (see :mod:`services.sim.service`)."""

import os

# Offscreen rendering: EGL (Mesa) is the backend that works headless here; a caller may override.
os.environ.setdefault("MUJOCO_GL", "egl")

from services.sim.service import main  # after the GL backend is chosen

if __name__ == "__main__":
    raise SystemExit(main())
