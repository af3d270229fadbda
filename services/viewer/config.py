"""The viewer's frozen config (TOML section ``[viewer]``), validated on construction."""

from __future__ import annotations

from dataclasses import dataclass

from shared.codec import check

# How long the maps show feature-map deltas (the blueprint's window): a full map must come
# more often than this, so the last full map plus the deltas since is the whole map.
FEATURE_DELTA_WINDOW_S = 75.0


# Compaction seconds allowed per MB of recording (shared with the supervisor's stop wait).
COMPACT_S_PER_MB = 0.3


@dataclass(frozen=True)
class ViewerConfig:
    # Where the recording goes; `--out` overrides it.
    out_path: str = "recording.rrd"
    # Also serve the recording over gRPC on 127.0.0.1 for a Rerun viewer to open (`--live`).
    live: bool = False
    # gRPC port of that server; 0 picks a free one.
    live_port: int = 0
    # What the live server keeps for viewers that connect late (oldest data dropped beyond;
    # a 10-minute two-robot run is ~70 MB compressed on file, a few times that in memory).
    live_memory_limit: str = "1GiB"
    # With --live, Rerun sends a chunk at least this often (the file's 5 s would make the
    # live view lag by up to 5 s); the file is compacted on close anyway.
    live_batch_flush_s: float = 0.2
    # Scenario drawn as the home's walls and furniture; "" means the default home.
    scenario_path: str = ""
    # Rerun application id (viewers group recordings by it).
    application_id: str = "nao-home"
    # Recording id; "" lets Rerun pick a random one.
    recording_id: str = ""
    # JPEG quality of the logged camera images (raw RGB is ~30x larger; 60: ~7.5 KB a frame).
    jpeg_quality: int = 60
    # Log every n-th camera frame of each robot (2: 5 Hz of the 10 Hz camera, which keeps a
    # 10-minute two-robot run under 100 MB); detection boxes follow the logged frames.
    camera_every_n: int = 2
    # Laplacian edge image of every n-th *logged* frame (0: none); ~1 ms each plus PNG.
    edges_every_n: int = 2
    # Draw the pose triangle and covariance ellipse of every n-th pose (2: 10 Hz); the
    # trajectory keeps every pose, and the last pose is always drawn.
    pose_every_n: int = 2
    # Poses gathered into one trajectory segment row (20 Hz poses -> 4 rows/s at 5).
    trajectory_batch_poses: int = 5
    # Rows of trajectory segments, pose shapes, detection boxes, camera frames and edge images
    # sent in one column call per entity (10: the file gets the same rows, for ~a tenth of
    # Rerun's per-row Python cost; segments reach the recording 2.5 s late, poses 1 s, camera
    # frames 2 s). --live sends every row at once (live_rows_per_send).
    strip_rows_per_send: int = 10
    # The same with --live: 1 keeps the live view current.
    live_rows_per_send: int = 1
    # IMU/sonar rows buffered per robot before one send_columns call (100 = 5 s of IMU; every
    # call is a chunk of its own, ~2 KB of headers).
    series_flush_rows: int = 100
    # Feature maps and occupancy grids (published every ~1 s, each the whole map) are logged
    # at most this often in sim time (the newest one is always logged at the end).
    map_every_s: float = 5.0
    # A full feature map this often; in between only new or moved points (a 10-minute run's
    # maps hold thousands of points: full maps every 5 s were most of the file).
    map_full_every_s: float = 60.0
    # A feature that moved more than this since it was drawn is drawn again.
    map_moved_m: float = 0.05
    # Rerun batches rows into one chunk per entity for this long when recording to a file
    # (each chunk costs ~2 KB of headers: 0.2 s made 40 % of a run's file).
    batch_flush_s: float = 5.0
    # Compact the file after closing it (`rerun rrd optimize`: ~15-40 % smaller); a failure or
    # a kill keeps the uncompacted file. Done anyway without stream_footer (it writes the footer).
    optimize_on_close: bool = True
    # Let Rerun's file sink write the footer (the chunk manifest) itself. It then keeps every
    # chunk's manifest entry in memory until the file closes: ~500 chunks per sim-minute in a
    # two-robot run, the viewer's RSS grew ~2 MB per sim-minute (issue 8). False: the file is
    # streamed without a footer and the compaction on close writes it (the supervisor's repair
    # does after a crash or a failed compaction).
    stream_footer: bool = False
    # Longest time the compaction may take (plus the per-MB part below): within the
    # supervisor's stop wait for the viewer (15 s + the same per-MB part), so a slow
    # compaction is given up (file kept as is, repaired) before the viewer would be killed.
    optimize_timeout_s: float = 10.0
    # ... plus this much per MB of recording: compaction is linear in the file (a 96 MB file
    # took 21.6 s wall on a loaded 2-core machine, 3 s of CPU); the supervisor waits as long.
    optimize_timeout_s_per_mb: float = COMPACT_S_PER_MB
    # The worker sweeps the Zenoh channels this often (it polls them: there is no wake-up per
    # sample). Batches cost less CPU than the same samples one wake-up each.
    batch_period_s: float = 0.1
    # Samples each low-rate stream's Zenoh channel holds (maps, grids, logs, alerts, hazards,
    # the team map, truth objects: nothing of them may be lost, so a full channel makes Zenoh
    # wait, i.e. back-pressure). 512 is minutes of each of them.
    channel_capacity: int = 512
    # Samples each high-rate stream's channel holds (sensors, poses, truth poses, detections,
    # the clock): a ring, the oldest dropped when the viewer is that far behind (a gap in the
    # recording, counted; the fleet is never held up by its observer). It bounds the memory
    # of a viewer that falls behind for good on a loaded machine: each waiting sample holds
    # its Zenoh receive buffer (a camera frame: ~230 KB), so 256 is at most ~60 MB a stream;
    # with 4096 FIFO slots a starved viewer grew 20-47 MB per sim-minute (issue #21's soak).
    # 256 is ~2 sim-s of a two-robot fleet's sensors; a quiet machine's largest sweep, all
    # streams together, was 65-119 samples (docs/experiments-viewer.md).
    stream_channel_capacity: int = 256
    # Niceness added to the viewer's threads once they are up (0-19; Linux), all but Zenoh's
    # (which only copy samples into the queue and must keep reading the socket). The recorder
    # is not on the lockstep's path: it yields the cores to the sim and the agents and
    # catches up in their idle moments (its queue absorbs the difference). When the viewer
    # leads its own session (as the supervisor starts it), the session's scheduler group
    # (Linux autogroup) gets this niceness too: between sessions only that one counts. 15 is
    # ten below the agents' groups (AgentConfig.session_nice 5): a tenth of their weight.
    nice: int = 15
    # Zenoh's own threads (receive, transmit, ...) get ``nice`` too. Their copying of ~4.6 MB/s
    # of camera frames at full priority cost the sim half the viewer's overhead
    # (docs/experiments-viewer.md). False keeps them at normal priority, for a machine so
    # loaded that a niced socket reader would hold up the router.
    nice_zenoh_threads: bool = True
    # Longest wait for the recording to reach the file when stopping.
    flush_timeout_s: float = 10.0
    # When the recording's file system has less free space than this, the viewer stops
    # recording (the file is closed while it is still whole), says so, and drops what it
    # receives from then on; the run goes on. 0: never.
    min_free_mb: float = 200.0
    # How often the free space is looked at (s).
    disk_check_s: float = 2.0
    # The recording is cut into segments of this many sim-seconds (one hour: a 10-minute run
    # is one file): the newest is ``out_path``, finished ones ``<stem>.seg-NNNN.rrd``, each
    # valid on its own, all one recording id (services/viewer/segments.py). 0: one file.
    segment_sim_s: float = 3600.0
    # Finished segments kept, oldest deleted first (24: a day of hourly segments); 0: all.
    segment_keep: int = 24
    # ... and at most this many MB of them together (a two-robot hour is ~350 MB); 0: any.
    segment_keep_mb: float = 10000.0

    @property
    def rows_per_send(self) -> int:
        """Strip rows per column call in the current mode."""
        return self.live_rows_per_send if self.live else self.strip_rows_per_send

    def __post_init__(self) -> None:
        check(bool(self.out_path), "out_path", "must not be empty")
        check(0 <= self.live_port <= 65535, "live_port", "must be within [0, 65535]")
        check(1 <= self.jpeg_quality <= 100, "jpeg_quality", "must be within [1, 100]")
        check(self.min_free_mb >= 0, "min_free_mb", "must be >= 0")
        check(self.disk_check_s > 0, "disk_check_s", "must be > 0")
        check(
            self.segment_sim_s == 0 or self.segment_sim_s >= 10,
            "segment_sim_s",
            "must be 0 (one file) or >= 10",
        )
        check(self.segment_keep >= 0, "segment_keep", "must be >= 0 (0: keep all)")
        check(self.segment_keep_mb >= 0, "segment_keep_mb", "must be >= 0 (0: any size)")
        check(self.camera_every_n >= 1, "camera_every_n", "must be >= 1")
        check(self.edges_every_n >= 0, "edges_every_n", "must be >= 0")
        check(self.pose_every_n >= 1, "pose_every_n", "must be >= 1")
        check(self.trajectory_batch_poses >= 1, "trajectory_batch_poses", "must be >= 1")
        check(self.strip_rows_per_send >= 1, "strip_rows_per_send", "must be >= 1")
        check(self.live_rows_per_send >= 1, "live_rows_per_send", "must be >= 1")
        check(self.series_flush_rows >= 1, "series_flush_rows", "must be >= 1")
        check(0.005 <= self.batch_period_s <= 1.0, "batch_period_s", "must be within [0.005, 1]")
        check(self.channel_capacity >= 16, "channel_capacity", "must be >= 16")
        check(self.stream_channel_capacity >= 16, "stream_channel_capacity", "must be >= 16")
        check(0 <= self.nice <= 19, "nice", "must be within [0, 19]")
        check(self.flush_timeout_s > 0, "flush_timeout_s", "must be > 0")
        check(self.map_every_s >= 0, "map_every_s", "must be >= 0")
        check(
            self.map_every_s <= self.map_full_every_s < FEATURE_DELTA_WINDOW_S,
            "map_full_every_s",
            f"must be within [map_every_s, {FEATURE_DELTA_WINDOW_S})",
        )
        check(self.map_moved_m >= 0, "map_moved_m", "must be >= 0")
        check(self.batch_flush_s > 0, "batch_flush_s", "must be > 0")
        check(self.live_batch_flush_s > 0, "live_batch_flush_s", "must be > 0")
        check(bool(self.live_memory_limit), "live_memory_limit", "must not be empty")
        check(self.optimize_timeout_s > 0, "optimize_timeout_s", "must be > 0")
        check(self.optimize_timeout_s_per_mb >= 0, "optimize_timeout_s_per_mb", "must be >= 0")
