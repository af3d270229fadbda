"""The viewer service: subscribes to everything and records it with Rerun (an .rrd file,
optionally streamed to a local viewer). ``report`` draws the run's SLAM plots offline."""

from services.viewer.repair import repair_rrd

__all__ = ["repair_rrd"]
