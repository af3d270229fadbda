"""``python -m services.viewer``: subscribe to everything nao-home publishes and record it
with Rerun to an .rrd file (``--out``), optionally streaming to a local viewer (``--live``).

It only consumes. Zenoh's receive threads put every sample into its subscriber's Rust-side
FIFO channel, and one worker thread sweeps the channels every 0.1 s
(:class:`services.viewer.channels.ChannelPump`), so the session is never held up by Python.
SIGTERM/SIGINT flush the recording and disconnect; the file is streamed without Rerun's footer
(whose chunk manifest Rerun would hold in memory for the whole run) and the compaction on
close writes it (:func:`finish_file`). After a SIGKILL, or if the compaction
fails (exit code 3), the supervisor calls :func:`services.viewer.repair_rrd`.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from datetime import timedelta
from pathlib import Path

# isort: off
from services.viewer import allocator  # noqa: F401 - first: sets mimalloc's options for rerun
import rerun as rr
import rerun_bindings
import zenoh

# isort: on
from services.viewer import entities as ent
from services.viewer import live, trace
from services.viewer.blueprint import build_blueprint
from services.viewer.channels import ChannelPump, duty_from_env
from services.viewer.config import ViewerConfig
from services.viewer.home import home_geometry
from services.viewer.recorder import Recorder
from services.viewer.repair import RepairError, optimize_rrd
from services.viewer.segments import Segmenter
from shared import keys
from shared.codec import DecodeError
from shared.config import ConfigError, load
from shared.messages import (
    Alert,
    CameraFrame,
    ClockTick,
    FeatureMap,
    FrameDetections,
    Hazard,
    ImuBatch,
    LogLine,
    MergedMap,
    OccupancyGrid,
    OdometryIncrement,
    PoseEstimate,
    SonarReading,
    TruthObjects,
    TruthPose,
)
from shared.priority import lower_session_group
from shared.profiling import memtraced
from shared.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario
from shared.session import ServiceContext, add_zenoh_args, setup_logging, zenoh_config_from_args

NAME = "viewer"
log = logging.getLogger("nao_home.viewer")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m services.viewer", description=__doc__.split("\n")[0]
    )
    p.add_argument("--out", metavar="FILE", help="recording file (default recording.rrd)")
    p.add_argument(
        "--live",
        action="store_true",
        help="also serve the recording on 127.0.0.1 for a Rerun viewer to connect",
    )
    p.add_argument(
        "--live-port",
        type=int,
        metavar="PORT",
        help="gRPC port of the live stream (default: a free one)",
    )
    p.add_argument(
        "--scenario", metavar="FILE", help="scenario whose walls and furniture are drawn"
    )
    p.add_argument(
        "--segment-s",
        type=float,
        metavar="SIM_S",
        help="cut the recording every SIM_S sim-seconds (default 3600; 0: one file)",
    )
    add_zenoh_args(p)
    return p.parse_args(argv)


def file_sink_of(cfg: ViewerConfig) -> rr.FileSink:
    """The recording's file sink. Without ``cfg.stream_footer`` it keeps no per-chunk state:
    with a footer, Rerun holds every chunk's manifest entry in memory for the whole run (the
    viewer's only growth in a 30-minute soak); :func:`finish_file` writes the footer."""
    return rr.FileSink(cfg.out_path, write_footer=cfg.stream_footer)


def finish_file(cfg: ViewerConfig) -> bool:
    """After the stream is closed: compact the file (``optimize_on_close``), which also gives
    a file streamed without footer its footer. Returns whether the file now has its footer (if
    not, the viewer exits non-zero and the supervisor repairs the file)."""
    path = Path(cfg.out_path)
    if cfg.optimize_on_close or not cfg.stream_footer:
        try:
            size_mb = path.stat().st_size / 1e6 if path.is_file() else 0.0
            optimize_rrd(path, cfg.optimize_timeout_s + cfg.optimize_timeout_s_per_mb * size_mb)
        except RepairError as exc:
            log.warning("viewer: recording kept uncompacted: %s", exc)
    return path.is_file() and rerun_bindings.check_for_rrd_footer(str(path))


def open_recording(
    cfg: ViewerConfig,
    robot_ids: list[str],
    bounds_m: tuple[float, float, float, float] | None = None,
) -> tuple[rr.RecordingStream, str | None]:
    """The recording stream on its file (and, with ``cfg.live``, a loopback gRPC server);
    returns it and the live URL (None without ``--live`` or if the server did not start:
    the file is recorded either way)."""
    flush_s = cfg.live_batch_flush_s if cfg.live else cfg.batch_flush_s
    batcher = rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=flush_s), flush_num_bytes=8 << 20)
    rec = rr.RecordingStream(
        cfg.application_id, recording_id=cfg.recording_id or None, batcher_config=batcher
    )
    Path(cfg.out_path).parent.mkdir(parents=True, exist_ok=True)
    blueprint = build_blueprint(robot_ids, bounds_m)
    file_sink = file_sink_of(cfg)
    if not cfg.live:
        rec.set_sinks(file_sink, default_blueprint=blueprint)
        return rec, None
    try:
        server = live.live_sink(cfg.live_port, cfg.live_memory_limit)
        rec.set_sinks(file_sink, server, default_blueprint=blueprint)
        live.check_serving(server.uri)
    except live.LiveError as exc:
        log.warning("viewer: no live stream (%s); recording to the file only", exc)
        rec.set_sinks(file_sink_of(cfg), default_blueprint=blueprint)
        return rec, None
    live.write_url(cfg.out_path, server.uri)
    return rec, server.uri


def _same(field: str, from_key: str | None, in_msg: str) -> None:
    if from_key != in_msg:
        raise DecodeError(field, f"{in_msg!r} does not match the key's {from_key!r}")


def decode(cls, payload: bytes):
    """The message in ``payload`` (``cls.decode``: msgspec for JSON, the binary camera frame)."""
    return cls.decode(payload)


def stream_keys() -> frozenset[str]:
    """The high-rate streams, read through ring channels (``stream_channel_capacity``): when
    the viewer is far behind, their oldest samples go. The clock is one: its newest tick (the
    final one at the end) is never the one dropped."""
    return frozenset(
        {
            keys.sensors_all(),
            keys.pose_all(),
            keys.truth_pose_all(),
            keys.detections_all(),
            keys.clock(),
        }
    )


def handlers(recorder: Recorder) -> dict[str, Callable[[str, bytes], None]]:
    """Key expression -> handler(key, payload); decoding errors propagate as DecodeError."""

    def robot_msg(cls, method):
        def h(key: str, payload: bytes) -> None:
            msg = decode(cls, payload)
            _same("robot_id", keys.robot_of(key), msg.robot_id)
            method(msg)

        return h

    def robot_log(key: str, payload: bytes) -> None:
        rid = keys.robot_of(key)
        if rid is None:
            raise DecodeError("key", f"{key} names no robot")
        recorder.log_line(ent.robot_log(rid), decode(LogLine, payload))

    def service_log(key: str, payload: bytes) -> None:
        parts = key.split("/")  # home/service/<name>/log
        recorder.log_line(ent.service_log(parts[2]), decode(LogLine, payload))

    def hazard(key: str, payload: bytes) -> None:
        msg = decode(Hazard, payload)
        _same("hazard_id", keys.hazard_id_of(key), msg.hazard_id)
        recorder.hazard(msg)

    sensor_kinds = {
        "camera": robot_msg(CameraFrame, recorder.camera),
        "imu": robot_msg(ImuBatch, recorder.imu),
        "sonar": robot_msg(SonarReading, recorder.sonar),
        "odometry": robot_msg(OdometryIncrement, recorder.odometry),
    }

    def sensor(key: str, payload: bytes) -> None:
        kind = key.rsplit("/", 1)[-1]
        h = sensor_kinds.get(kind)
        if h is None:
            raise DecodeError("key", f"unknown sensor kind {kind!r}")
        h(key, payload)

    return {
        keys.pose_all(): robot_msg(PoseEstimate, recorder.pose),
        keys.feature_map_all(): robot_msg(FeatureMap, recorder.feature_map),
        keys.detections_all(): robot_msg(FrameDetections, recorder.detections),
        keys.grid_all(): robot_msg(OccupancyGrid, recorder.grid),
        keys.log_all(): robot_log,
        keys.service_log_all(): service_log,
        keys.alert_all(): robot_msg(Alert, recorder.alert),
        keys.hazards_all(): hazard,
        keys.team_map(): lambda _k, p: recorder.team_map(decode(MergedMap, p)),
        keys.truth_pose_all(): robot_msg(TruthPose, recorder.truth_pose),
        keys.truth_objects(): lambda _k, p: recorder.truth_objects(decode(TruthObjects, p)),
        keys.clock(): lambda _k, p: recorder.clock(decode(ClockTick, p)),
        keys.sensors_all(): sensor,
    }


# Zenoh's own threads (receive, transmit, network, accept, application runtimes): with
# ``nice_zenoh_threads = false`` they stay at normal priority (a starved viewer that stopped
# reading its socket would make the router hold up the sim's reliable publishers behind it).
ZENOH_THREADS = ("rx-", "tx-", "net-", "acc-", "app-")


def lower_priority(nice: int, keep: tuple[str, ...] = ZENOH_THREADS) -> list[int]:
    """Add ``nice`` to the niceness of every thread of this process but those whose name
    starts with one of ``keep`` (Linux niceness is per thread). Returns the threads lowered."""
    tasks = Path("/proc/self/task")
    if nice <= 0 or not hasattr(os, "setpriority") or not tasks.is_dir():
        return []
    done = []
    for task in tasks.iterdir():
        try:
            if (task / "comm").read_text().strip().startswith(keep):
                continue
            tid = int(task.name)
            now = os.getpriority(os.PRIO_PROCESS, tid)
            os.setpriority(os.PRIO_PROCESS, tid, min(19, now + nice))
            done.append(tid)
        except OSError:  # the thread ended meanwhile, or not allowed: it runs as it is
            pass
    return done


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds per thread name of this process (Linux /proc; {} elsewhere): where the
    viewer's CPU goes besides its own worker (Zenoh's receive threads, Rerun's encoders)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for stat in Path("/proc/self/task").glob("*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue  # the thread ended meanwhile
        name = text[text.index("(") + 1 : text.rindex(")")]
        f = text[text.rindex(")") + 2 :].split()
        out[name] = out.get(name, 0.0) + (int(f[11]) + int(f[12])) / tick  # utime + stime
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _clock_handler(
    ctx: ServiceContext, recorder: Recorder, pump: ChannelPump, segmenter: Segmenter
) -> Callable[[str, bytes], None]:
    """Record the clock, cutting the recording where a segment ends; on the final tick say
    what was recorded (the supervisor and the tests read this line to know the viewer has
    seen the whole run)."""

    first: list[float] = []  # CPU seconds when the first tick came: startup apart

    def h(_key: str, payload: bytes) -> None:
        msg = decode(ClockTick, payload)
        if not msg.final and segmenter.due(msg.t_s):
            t0 = time.monotonic()
            done = segmenter.cut(msg.t_s)
            ctx.console(
                keys.service_log(NAME),
                msg.tick,
                msg.t_s,
                "INFO",
                f"viewer: recording segment {done.name} finished at sim {msg.t_s:.0f} s "
                f"({time.monotonic() - t0:.2f} s to cut); recording on in {segmenter.out_path.name}",
            )
        recorder.clock(msg)
        if not first:
            first.append(time.process_time())
        if msg.final:
            cpu = time.process_time()
            counts = ", ".join(f"{k}={v}" for k, v in sorted(recorder.counts.items()))
            dropped = f"dropped by the duty cycle {pump.dropped}; " if pump.dropped else ""
            ctx.console(
                keys.service_log(NAME),
                msg.tick,
                msg.t_s,
                "INFO",
                f"viewer: run finished at tick {msg.tick}; recorded {counts}; "
                f"bad input {ctx.bad_input.total}; max backlog {pump.max_backlog}; "
                f"full stream channels {pump.ring_full} (oldest samples dropped); {dropped}"
                f"cpu {cpu:.1f} s ({cpu - first[0]:.2f} s since the first tick; worker "
                f"{pump.cpu_s():.2f} s; by thread: "
                + ", ".join(f"{n} {c:.2f}" for n, c in list(thread_cpu_s().items())[:6])
                + ")",
            )

    return h


def _query_hazards(ctx: ServiceContext, handle: Callable[[str, bytes], None]) -> None:
    """Ask the registry for the hazards it already holds (the viewer may start late)."""

    def on_reply(reply) -> None:
        try:
            sample = reply.ok
            if sample is not None:
                handle(str(sample.key_expr), sample.payload.to_bytes())
        except DecodeError as exc:
            ctx.bad_input.record(keys.hazards_all(), exc)
        except Exception:  # logged: a reply must not kill the session's thread
            log.exception("viewer: hazard reply failed")

    assert ctx.session is not None
    ctx.session.get(keys.hazards_all(), on_reply, timeout=5.0)


def free_mb(path: str) -> float:
    """Free megabytes on the file system that holds ``path``."""
    return shutil.disk_usage(Path(path).resolve().parent).free / 1e6


def watch_disk(ctx: ServiceContext, cfg: ViewerConfig, recorder: Recorder, pump) -> bool:
    """Wait for the stop signal, looking at the recording's free space every
    ``disk_check_s``; below ``min_free_mb`` stop recording (the file is flushed and closed
    while whole), say so, and drop everything from then on. Returns whether it stopped so."""
    while not ctx.stop_event.wait(cfg.disk_check_s):
        if cfg.min_free_mb <= 0:
            continue
        free = free_mb(cfg.out_path)
        if free >= cfg.min_free_mb:
            continue
        pump.discard()
        recorder.close()
        text = (
            f"viewer: only {free:.0f} MB free on the recording's disk (min_free_mb "
            f"{cfg.min_free_mb:g}): stopped recording to {cfg.out_path}; the run goes on"
        )
        log.error("%s", text)
        ctx.console(keys.service_log(NAME), 0, 0.0, "ERROR", text)
        ctx.wait()
        return True
    return False


def _segmenter(
    cfg: ViewerConfig,
    recorder: Recorder,
    recording_id: str | None,
    live_url: str | None,
    bounds_m: tuple[float, float, float, float] | None,
) -> Segmenter:
    """The recording's segmenter: each new segment is a new stream with the same recording
    id on the same file (and, with ``--live``, a new live server on the same port: a viewer
    reconnects to the same URL; a late one gets the current segment)."""
    state = {"live_url": live_url}

    def open_next() -> None:
        url = state["live_url"]
        port = live.port_of(url) if url else cfg.live_port
        seg_cfg = replace(
            cfg, recording_id=recording_id or "", live=url is not None, live_port=port
        )
        rec, new_url = open_recording(seg_cfg, recorder.blueprint_robots, bounds_m)
        if url is not None and new_url is None:
            live.url_file(cfg.out_path).unlink(missing_ok=True)
        state["live_url"] = new_url
        recorder.restart_on(rec)

    return Segmenter(
        cfg.out_path,
        cfg.segment_sim_s,
        cfg.segment_keep,
        cfg.segment_keep_mb,
        close_current=recorder.end_stream,
        open_next=open_next,
        # in the background, unhurried: ten times what the stop allows for the same size
        compact_timeout_s=lambda p: (
            10.0 * (cfg.optimize_timeout_s + cfg.optimize_timeout_s_per_mb * p.stat().st_size / 1e6)
        ),
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.log_level)
    try:
        cfg = load(ViewerConfig, args.config, "viewer")
        cfg = replace(
            cfg,
            out_path=args.out or cfg.out_path,
            live=args.live or cfg.live,
            live_port=cfg.live_port if args.live_port is None else args.live_port,
            scenario_path=args.scenario or cfg.scenario_path,
            segment_sim_s=cfg.segment_sim_s if args.segment_s is None else args.segment_s,
        )
        zcfg = zenoh_config_from_args(args)
        scenario = load_scenario(cfg.scenario_path or DEFAULT_SCENARIO)
        duty_s = duty_from_env(os.environ)
    except (ConfigError, ScenarioError, DecodeError, ValueError) as exc:
        print(f"viewer: {exc}", file=sys.stderr)
        return 2
    bounds = home_geometry(scenario).bounds()
    rec, live_url = open_recording(cfg, [r.id for r in scenario.robots], bounds)
    recorder = Recorder(rec, cfg, scenario)
    segmenter = _segmenter(cfg, recorder, rec.get_recording_id(), live_url, bounds)
    ctx = ServiceContext(NAME, zcfg)
    disk_full = False
    try:
        with memtraced(NAME), ctx:
            ctx.on_close(recorder.close)  # runs last: after every subscriber is gone
            trace_path = os.environ.get(trace.ENV_VAR)
            trace_file = open(trace_path, "wb") if trace_path else None  # noqa: SIM115
            if trace_file is not None:
                ctx.on_close(trace_file.close)  # after the worker has stopped
            pump = ChannelPump(ctx.bad_input.record, trace_file, cfg.batch_period_s, duty_s)
            if duty_s > 0:
                log.warning(
                    "viewer: benchmark duty cycle: samples dropped unread every other %.1f s "
                    "(the recording has gaps)",
                    duty_s,
                )
            table = handlers(recorder)
            table[keys.clock()] = _clock_handler(ctx, recorder, pump, segmenter)
            # Sweep order: sensors first (a camera frame before the agent's boxes for it, which
            # follow it on the wire), the clock last (a final tick after what came before it).
            order = [keys.sensors_all()] + [
                k for k in table if k not in (keys.sensors_all(), keys.clock())
            ]
            table = {k: table[k] for k in [*order, keys.clock()]}
            assert ctx.session is not None
            streams = stream_keys()
            for key_expr, handler in table.items():
                # Zenoh's receive threads fill the channel without Python (no GIL wait)
                ring = key_expr in streams
                if ring:
                    sub = ctx.session.declare_subscriber(
                        key_expr, zenoh.handlers.RingChannel(cfg.stream_channel_capacity)
                    )
                else:
                    sub = ctx.session.declare_subscriber(
                        key_expr, zenoh.handlers.FifoChannel(cfg.channel_capacity)
                    )
                ctx.on_close(sub.undeclare)
                pump.add(
                    sub,
                    handler,
                    always=key_expr == keys.clock(),
                    ring=cfg.stream_channel_capacity if ring else 0,
                )
            ctx.on_close(pump.close)  # runs before the undeclares: what is waiting is handled
            pump.start()
            _query_hazards(ctx, lambda k, p: pump.put(table[keys.hazards_all()], k, p))
            # Every thread is up now (Rerun's, the worker, Zenoh's): they yield.
            lower_priority(cfg.nice, () if cfg.nice_zenoh_threads else ZENOH_THREADS)
            if lower_session_group(cfg.nice):
                log.info("viewer: session scheduler group at nice %d", cfg.nice)
            ctx.announce()
            log.info("viewer: recording to %s", cfg.out_path)
            if live_url is not None:
                ctx.console(
                    keys.service_log(NAME), 0, 0.0, "INFO", f"viewer: {live.how_to_open(live_url)}"
                )
            disk_full = watch_disk(ctx, cfg, recorder, pump)
    finally:
        segmenter.stop()  # a segment's compaction under way: the supervisor finishes it
        recorder.close()  # also when the router never answered: the file is still finished
        if live_url is not None:  # the server is gone with the stream: no stale URL
            live.url_file(cfg.out_path).unlink(missing_ok=True)
    if disk_full:
        # No room to compact: the file stays as streamed (readable, no footer).
        log.warning("viewer: %s kept as streamed (stopped for lack of space)", cfg.out_path)
        return 0
    complete = finish_file(cfg)
    log.info(
        "viewer: stopped; logged %s; bad input %d; full stream channels %d",
        recorder.counts,
        ctx.bad_input.total,
        pump.ring_full,
    )
    if not complete:
        log.warning("viewer: %s has no footer (the supervisor repairs it)", cfg.out_path)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
