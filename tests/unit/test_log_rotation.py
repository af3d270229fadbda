"""The supervisor's service logs: rotated at line ends past their size, the oldest dropped
beyond ``keep``, no line lost or split among the files kept, and a child's output through
the pipe arrives whole once the child has exited."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from deploy.logs import RotatingLog, pipe_into


def _kept(path, keep):
    files = [path.with_name(f"{path.name}.{i}") for i in range(keep, 0, -1)] + [path]
    return [f for f in files if f.exists()]


def test_rotates_at_line_ends_and_keeps_the_newest(tmp_path):
    path = tmp_path / "agent.log"
    log = RotatingLog(path, max_bytes=1024, keep=3)
    lines = [f"line {i:05d} {'x' * (i % 37)}\n".encode() for i in range(400)]
    for i in range(0, len(lines), 7):  # chunks that end mid-way through the lines
        log.write(b"".join(lines[i : i + 7])[:-3])
        log.write(b"".join(lines[i : i + 7])[-3:])
    log.close()
    files = _kept(path, 3)
    assert len(files) == 4 and not path.with_name("agent.log.4").exists()
    kept = b""
    for f in files:
        data = f.read_bytes()
        assert len(data) <= 1024
        assert data.endswith(b"\n")  # cut at a line end: no line split between two files
        kept += data
    written = b"".join(lines)
    assert written.endswith(kept)  # the newest lines, in order, none missing in between
    assert kept.startswith(b"line ")
    assert log.rotations > 3


def test_a_line_longer_than_the_limit_is_cut_and_bad_settings_refused(tmp_path):
    log = RotatingLog(tmp_path / "s.log", max_bytes=1024, keep=1)
    log.write(b"y" * 3000 + b"\n")
    log.close()
    assert (tmp_path / "s.log.1").stat().st_size == 1024
    assert (tmp_path / "s.log").read_bytes() == b"y" * (3000 - 2048) + b"\n"
    with pytest.raises(ValueError, match="max_bytes"):
        RotatingLog(tmp_path / "t.log", max_bytes=10, keep=1)
    with pytest.raises(ValueError, match="keep"):
        RotatingLog(tmp_path / "t.log", max_bytes=2048, keep=0)


def test_a_childs_output_reaches_the_log_through_the_pipe(tmp_path):
    log = RotatingLog(tmp_path / "c.log", max_bytes=4096, keep=5)
    out, thread = pipe_into(log)
    code = "import sys\nfor i in range(500): print(f'out {i}')\nsys.stderr.write('err end\\n')"
    try:
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=out, stderr=subprocess.STDOUT)
    finally:
        os.close(out)
    assert proc.wait(30) == 0
    thread.join(10)
    assert not thread.is_alive()
    log.close()
    text = b"".join(f.read_bytes() for f in _kept(tmp_path / "c.log", 5)).decode()
    assert text.splitlines()[-1] == "err end"
    assert [ln for ln in text.splitlines() if ln.startswith("out")][-1] == "out 499"
