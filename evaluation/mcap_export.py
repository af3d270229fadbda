"""``nao-home export mcap RUN_DIR OUT.mcap``: a run folder as MCAP with Foxglove's schemas.

Protobuf-encoded Foxglove schemas (``foxglove-schemas-protobuf``), the encoding both
Foxglove and Rerun's MCAP loader interpret. Log time = sim time (ns from the run's start);
every message is in the ``world`` frame (the plan's: x east, y north, metres).

| topic | schema | from |
|---|---|---|
| ``/<id>/pose``, ``/<id>/truth_pose``, ``/<id>/odom_pose`` | foxglove.PoseInFrame | ``<id>_est.tum``, ``truth_<id>.tum``, ``<id>_odom.tum``, one message a row |
| ``/<id>/pose_covariance`` | JSON (jsonschema) | ``<id>_est_cov.csv``, one a row |
| ``/<id>/path`` | foxglove.PosesInFrame | the estimated path so far (1 Hz poses), every ``PATH_PERIOD_S`` |
| ``/map`` | foxglove.Grid | ``team_map/map_*.npz`` (every 10 s and the final one) |
| ``/<id>/grid`` | foxglove.Grid | ``grid_<id>.npz``, the agent's last grid, at the run's end |
| ``/hazards`` | foxglove.SceneUpdate | each change of the registry's hazards in ``recording.rrd`` (else ``hazards.json``, one per hazard at its first sighting) |
| ``/<id>/camera`` | foxglove.CompressedImage | JPEG frames of ``recording.rrd`` (the viewer's 5 Hz) |
| ``/log`` | foxglove.Log | console lines of ``recording.rrd`` (robots and services) |

Cell values of the grids: ``round(254 * P(occupied))``, 255 where never observed (the
``OccupancyGrid`` code). What the folder lacks is left out and said in the summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.writer import Writer
from mcap_protobuf.schema import register_schema

from shared.tum import read_tum

FRAME = "world"
PATH_PERIOD_S = 10.0  # a PosesInFrame of the estimated path this often (sim s)
HAZARD_RGBA = {
    "fire": (0.83, 0.18, 0.18, 1.0),
    "bottle": (0.10, 0.46, 0.82, 1.0),
    "plate": (0.48, 0.12, 0.64, 1.0),
    "misplaced_object": (0.94, 0.42, 0.0, 1.0),
    "misaligned_furniture": (0.36, 0.25, 0.22, 1.0),
}
LOG_LEVELS = {  # Rerun's TextLog levels -> foxglove.Log.Level names
    "TRACE": "DEBUG",
    "DEBUG": "DEBUG",
    "INFO": "INFO",
    "WARN": "WARNING",
    "WARNING": "WARNING",
    "ERROR": "ERROR",
    "CRITICAL": "FATAL",
}
COV_SCHEMA = {
    "title": "nao-home.PoseCovariance",
    "description": "The EKF's pose covariance (x, y, theta), m^2, m rad, rad^2",
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("t_s", "xx", "xy", "xt", "yy", "yt", "tt")},
}


@dataclass
class Summary:
    """Messages written per topic, their sim-time range, and what the run did not have."""

    counts: dict[str, int] = field(default_factory=dict)
    t_min_s: float = math.inf
    t_max_s: float = -math.inf
    missing: list[str] = field(default_factory=list)


def _ns(t_s: float) -> int:
    return max(0, int(round(t_s * 1e9)))


def _stamp(t_s: float) -> Timestamp:
    ns = _ns(t_s)
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _pose(x: float, y: float, yaw: float) -> Pose:
    p = Pose()
    p.position.x, p.position.y = float(x), float(y)
    p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return p


def grid_cells(logodds: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """uint8 cells as OccupancyGrid codes: round(254 * P(occupied)), 255 never observed."""
    p = 1.0 / (1.0 + np.exp(-np.asarray(logodds, dtype=float)))
    cells = np.rint(254 * p).astype(np.uint8)
    cells[~np.asarray(observed, dtype=bool)] = 255
    return cells


def grid_message(t_s: float, cells: np.ndarray, origin, resolution_m: float) -> Grid:
    h, w = cells.shape
    g = Grid(
        timestamp=_stamp(t_s),
        frame_id=FRAME,
        pose=_pose(origin[0], origin[1], 0.0),
        column_count=w,
        row_stride=w,
        cell_stride=1,
        fields=[PackedElementField(name="occupancy", offset=0, type=PackedElementField.UINT8)],
        data=np.ascontiguousarray(cells, dtype=np.uint8).tobytes(),  # row 0 south, as Grid's
    )
    g.cell_size.x = g.cell_size.y = float(resolution_m)
    return g


class _Out:
    """An MCAP writer keeping one channel per topic and the summary's counts."""

    def __init__(self, f):
        self.w = Writer(f)
        self.w.start(profile="", library="nao-home")
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        self.summary = Summary()

    def _channel(self, topic: str, msg) -> int:
        if topic not in self.channels:
            if isinstance(msg, dict):
                if "json" not in self.schemas:
                    self.schemas["json"] = self.w.register_schema(
                        COV_SCHEMA["title"], "jsonschema", json.dumps(COV_SCHEMA).encode()
                    )
                sid, enc = self.schemas["json"], "json"
            else:
                name = type(msg).DESCRIPTOR.full_name
                if name not in self.schemas:
                    self.schemas[name] = register_schema(self.w, type(msg))
                sid, enc = self.schemas[name], "protobuf"
            self.channels[topic] = self.w.register_channel(topic, enc, sid)
        return self.channels[topic]

    def put(self, topic: str, t_s: float, msg) -> None:
        data = json.dumps(msg).encode() if isinstance(msg, dict) else msg.SerializeToString()
        seq = self.summary.counts.get(topic, 0)
        ns = _ns(t_s)
        self.w.add_message(self._channel(topic, msg), ns, data, ns, sequence=seq)
        self.summary.counts[topic] = seq + 1
        self.summary.t_min_s = min(self.summary.t_min_s, t_s)
        self.summary.t_max_s = max(self.summary.t_max_s, t_s)


def robot_ids(run_dir: Path) -> list[str]:
    return sorted(p.name[: -len("_est.tum")] for p in run_dir.glob("*_est.tum"))


def _trajectories(out: _Out, run_dir: Path, rid: str) -> None:
    for topic, name in (
        ("pose", f"{rid}_est.tum"),
        ("truth_pose", f"truth_{rid}.tum"),
        ("odom_pose", f"{rid}_odom.tum"),
    ):
        path = run_dir / name
        if not path.is_file():
            out.summary.missing.append(name)
            continue
        t, x, y, yaw = read_tum(path)
        for k in range(len(t)):
            pose = _pose(x[k], y[k], yaw[k])
            out.put(
                f"/{rid}/{topic}",
                t[k],
                PoseInFrame(timestamp=_stamp(t[k]), frame_id=FRAME, pose=pose),
            )
        if topic == "pose" and len(t):
            _paths(out, rid, t, x, y, yaw)
    cov = run_dir / f"{rid}_est_cov.csv"
    if not cov.is_file():
        out.summary.missing.append(cov.name)
        return
    rows = np.loadtxt(cov, delimiter=",", skiprows=1, ndmin=2)
    names = ("t_s", "xx", "xy", "xt", "yy", "yt", "tt")
    for r in rows:
        out.put(
            f"/{rid}/pose_covariance", r[0], {n: float(v) for n, v in zip(names, r, strict=True)}
        )


def _paths(out: _Out, rid: str, t, x, y, yaw) -> None:
    """The estimated path up to each PATH_PERIOD_S (and the end), poses 1 s apart."""
    keep = np.flatnonzero(np.diff(np.floor(t), prepend=-1.0) > 0)  # the first pose of each second
    ends = [*np.arange(PATH_PERIOD_S, t[-1], PATH_PERIOD_S), t[-1]]
    for end in ends:
        idx = keep[t[keep] <= end]
        msg = PosesInFrame(timestamp=_stamp(end), frame_id=FRAME)
        msg.poses.extend(_pose(x[k], y[k], yaw[k]) for k in idx)
        out.put(f"/{rid}/path", end, msg)


def _grids(out: _Out, run_dir: Path, rids: list[str]) -> None:
    from evaluation.team import snapshot_paths

    snaps = snapshot_paths(run_dir)
    if not snaps:
        out.summary.missing.append("team_map/")
    for p in snaps:
        with np.load(p, allow_pickle=False) as z:
            cells = grid_cells(z["logodds"], z["observed"])
            out.put(
                "/map",
                float(z["t_s"]),
                grid_message(float(z["t_s"]), cells, z["origin"], float(z["resolution"])),
            )
    end = out.summary.t_max_s if math.isfinite(out.summary.t_max_s) else 0.0
    for rid in rids:
        p = run_dir / f"grid_{rid}.npz"
        if not p.is_file():
            out.summary.missing.append(p.name)
            continue
        with np.load(p, allow_pickle=False) as z:
            cells = grid_cells(z["logodds"], z["observed"])
            out.put(
                f"/{rid}/grid", end, grid_message(end, cells, z["origin"], float(z["resolution"]))
            )


def _hazard_entity(t_s: float, hid: str, htype: str, state: str, x: float, y: float) -> SceneEntity:
    e = SceneEntity(timestamp=_stamp(t_s), frame_id=FRAME, id=hid)
    e.metadata.add(key="type", value=htype)
    e.metadata.add(key="state", value=state)
    s = e.spheres.add()
    s.pose.CopyFrom(_pose(x, y, 0.0))
    s.pose.position.z = 0.1
    s.size.x = s.size.y = s.size.z = 0.25 if state == "confirmed" else 0.16
    s.color.r, s.color.g, s.color.b, s.color.a = HAZARD_RGBA.get(htype, (0.5, 0.5, 0.5, 1.0))
    txt = e.texts.add()
    txt.pose.CopyFrom(_pose(x, y, 0.0))
    txt.pose.position.z = 0.4
    txt.billboard, txt.scale_invariant, txt.font_size = True, True, 14.0
    txt.text = f"{hid} ({state})"
    txt.color.r = txt.color.g = txt.color.b = txt.color.a = 1.0
    return e


def _final_hazards(run_dir: Path) -> list[dict]:
    p = run_dir / "hazards.json"
    try:
        data = json.loads(p.read_text()) if p.is_file() else []
    except (json.JSONDecodeError, UnicodeDecodeError):
        data = []
    return [h for h in data if isinstance(h, dict) and "hazard_id" in h]


def _hazard_id(final: list[dict], htype: str, x: float, y: float, fallback: str) -> str:
    """The registry id of a recorded hazard point: the nearest final hazard of its type."""
    same = [h for h in final if h.get("hazard_type") == htype]
    if not same:
        return fallback
    return min(same, key=lambda h: math.hypot(h["x_m"] - x, h["y_m"] - y))["hazard_id"]


def _hazards_from_json(out: _Out, final: list[dict]) -> None:
    shown: list[dict] = []
    for h in sorted(final, key=lambda h: h["first_seen_t_s"]):
        shown.append(h)
        t = float(h["first_seen_t_s"])
        upd = SceneUpdate(
            deletions=[SceneEntityDeletion(timestamp=_stamp(t), type=SceneEntityDeletion.ALL)]
        )
        for s in shown:
            upd.entities.append(
                _hazard_entity(t, s["hazard_id"], s["hazard_type"], s["state"], s["x_m"], s["y_m"])
            )
        out.put("/hazards", t, upd)


def _from_recording(out: _Out, run_dir: Path, final: list[dict]) -> bool:
    """Camera frames, console lines and hazard changes from ``recording.rrd`` (and the
    segments before it, oldest first, on a run long enough to have them); False when there
    is no recording."""
    from services.viewer.segments import finished_segments

    rrd = run_dir / "recording.rrd"
    if not rrd.is_file():
        return False
    import pyarrow as pa
    import rerun.chunk as rrc

    chunks = (
        ch for f in [*finished_segments(rrd), rrd] for ch in rrc.RrdReader(f).stream().to_chunks()
    )
    for ch in chunks:
        path = ch.entity_path.strip("/")
        parts = path.split("/")
        b = ch.to_record_batch()
        if "sim_time" not in b.schema.names:
            continue
        t_s = [
            None if v is None else v / 1e9
            for v in b.column("sim_time").cast(pa.int64()).to_pylist()
        ]
        if (
            len(parts) == 3
            and parts[0] == "robots"
            and parts[2] == "camera"
            and "EncodedImage:blob" in b.schema.names
        ):
            for t, blob in zip(t_s, b.column("EncodedImage:blob").to_pylist(), strict=True):
                if t is None or not blob:
                    continue
                data = bytes(blob[0]) if isinstance(blob[0], list | bytes) else bytes(blob)
                img = CompressedImage(
                    timestamp=_stamp(t), frame_id=f"{parts[1]}/CameraTop", format="jpeg", data=data
                )
                out.put(f"/{parts[1]}/camera", t, img)
        elif parts[0] == "logs" and "TextLog:text" in b.schema.names:
            levels = (
                b.column("TextLog:level").to_pylist() if "TextLog:level" in b.schema.names else None
            )
            for k, (t, text) in enumerate(
                zip(t_s, b.column("TextLog:text").to_pylist(), strict=True)
            ):
                if t is None or not text:
                    continue
                lvl = (levels[k] or ["INFO"])[0] if levels else "INFO"
                log = Log(
                    timestamp=_stamp(t),
                    level=Log.Level.Value(LOG_LEVELS.get(str(lvl).upper(), "UNKNOWN")),
                    message=text[0],
                    name=parts[-1],
                )
                out.put("/log", t, log)
        elif path == "world/hazards" and "Points2D:positions" in b.schema.names:
            labels = (
                b.column("Points2D:labels").to_pylist()
                if "Points2D:labels" in b.schema.names
                else None
            )
            for k, (t, pts) in enumerate(
                zip(t_s, b.column("Points2D:positions").to_pylist(), strict=True)
            ):
                if t is None:
                    continue
                upd = SceneUpdate(
                    deletions=[
                        SceneEntityDeletion(timestamp=_stamp(t), type=SceneEntityDeletion.ALL)
                    ]
                )
                for i, (x, y) in enumerate(pts or []):
                    label = (
                        (labels[k] or [])[i]
                        if labels and labels[k] and i < len(labels[k])
                        else "hazard (tentative)"
                    )
                    htype, _, state = label.partition(" (")
                    hid = _hazard_id(final, htype, x, y, f"{htype}-{i + 1}")
                    upd.entities.append(_hazard_entity(t, hid, htype, state.rstrip(")"), x, y))
                out.put("/hazards", t, upd)
    return True


def export(run_dir: Path, out_path: Path) -> Summary:
    """Write ``out_path`` from ``run_dir``; returns what was written."""
    run_dir = Path(run_dir)
    rids = robot_ids(run_dir)
    if not rids:
        raise FileNotFoundError(f"{run_dir}: no <robot>_est.tum: not a nao-home run folder")
    with open(out_path, "wb") as f:
        out = _Out(f)
        for rid in rids:
            _trajectories(out, run_dir, rid)
        _grids(out, run_dir, rids)
        final = _final_hazards(run_dir)
        if not _from_recording(out, run_dir, final):
            out.summary.missing.append(
                "recording.rrd (no camera frames, console lines or hazard history)"
            )
            _hazards_from_json(out, final)
        out.w.add_metadata(
            "nao-home",
            {
                "run_dir": run_dir.name,
                "robots": ",".join(rids),
                "time": "sim seconds from the run's start",
            },
        )
        out.w.finish()
    return out.summary


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes the JSON channels (pose covariances) for ``mcap``'s reader."""

    def decoder_for(self, message_encoding: str, schema):
        return (lambda data: json.loads(data)) if message_encoding == "json" else None


def read_back(path: Path) -> dict[str, list[tuple[float, object]]]:
    """Every message of an MCAP file, decoded (protobuf and JSON), as topic -> [(sim s, msg)]
    in log-time order; any error of the reader is raised."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list[tuple[float, object]]] = {}
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for _, ch, msg, dec in r.iter_decoded_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((msg.log_time / 1e9, dec))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="nao-home export mcap", description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path, help="a run folder (runs/<timestamp>)")
    p.add_argument("out", type=Path, help="the MCAP file to write")
    a = p.parse_args(argv)
    try:
        s = export(a.run_dir, a.out)
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"nao-home export mcap: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {a.out}: {sum(s.counts.values())} messages, sim {s.t_min_s:.1f}-{s.t_max_s:.1f} s"
    )
    for topic, n in sorted(s.counts.items()):
        print(f"  {topic:28s} {n}")
    for m in s.missing:
        print(f"  not in the run: {m}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
