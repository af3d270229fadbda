"""benchmarks/sim_speed.py's bookkeeping: which process a CPU second belongs to (services by
their command line, the router inside the supervisor, a service's helper processes as the
service) and the argument parsing."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import pytest

from benchmarks.sim_speed import CpuSampler, machine_reference_ms, parse_resolution

RUN = "runs/nao-speed-x"  # a run folder; the sampler matches it in command lines


def test_service_names_from_command_lines(tmp_path):
    s = CpuSampler(RUN, tmp_path / "sim.log")
    py = sys.executable
    assert s._name(f"{py} -m services.sim --out-dir {RUN}") == "sim"
    assert s._name(f"{py} -m services.robot_agent --robot-id nao2 --out-dir {RUN}") == (
        "robot_agent:nao2"
    )
    assert s._name(f"{py} -m deploy.supervisor --out {RUN}") == "supervisor"
    assert s._name(f"{py} -m services.sim --out-dir /elsewhere") is None  # another run
    assert s._name(f"{py} -c spawn_main() --multiprocessing-fork") is None


def test_a_services_child_process_counts_as_the_service(tmp_path):
    """A process without the run folder in its command line, whose parent is a service (the
    sim's render helper), is added to that service."""
    marker = f"{tmp_path}/run"
    child = "import subprocess, sys; subprocess.run([sys.executable, '-c', 'while 1: pass'])"
    parent = subprocess.Popen(
        [sys.executable, "-c", child, "-m", "services.sim", "--out-dir", marker],
        start_new_session=True,
    )
    try:
        s = CpuSampler(marker, tmp_path / "sim.log")
        first = s._snapshot().get("sim", 0.0)
        deadline = time.monotonic() + 20
        while s._snapshot().get("sim", 0.0) < first + 0.3 and time.monotonic() < deadline:
            time.sleep(0.1)  # polling /proc for CPU time to accrue: there is no event for it
        assert s._snapshot()["sim"] >= first + 0.3  # the busy child is what accrues it
    finally:
        subprocess.run(["pkill", "-KILL", "-s", str(parent.pid)], check=False)
        parent.wait(10)


def test_resolution_parsing():
    assert parse_resolution("320x240") == (320, 240)
    with pytest.raises(argparse.ArgumentTypeError, match="WxH"):
        parse_resolution("320-240")


def test_machine_reference_is_a_positive_time():
    assert 0 < machine_reference_ms(repeats=1) < 10_000
