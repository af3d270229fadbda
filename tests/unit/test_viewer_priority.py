"""Service priorities: the viewer's ``lower_priority`` nices every thread, or all but the
ones named like Zenoh's when asked to keep them (Linux; run in a child process, whose
niceness cannot be raised back); ``shared.priority.lower_session_group`` lowers the session's
scheduler group only when the process leads its session; the agents' setting is validated."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

CHILD = r"""
import json, os, threading
from services.viewer.__main__ import ZENOH_THREADS, lower_priority

go = threading.Event()
threads = [threading.Thread(target=go.wait, name=n) for n in ("rx-0", "viewer-pump")]
for t in threads:
    t.start()
for t in threads:  # Python's thread names reach the kernel's comm only through prctl
    with open(f"/proc/self/task/{t.native_id}/comm", "w") as f:
        f.write(t.name)
keep = ZENOH_THREADS if os.environ["KEEP"] == "1" else ()
lowered = lower_priority(5, keep)
out = {t.name: os.getpriority(os.PRIO_PROCESS, t.native_id) for t in threads}
out["lowered"] = len(lowered)
go.set()
print(json.dumps(out))
"""


def _run(keep: bool) -> dict:
    res = subprocess.run(
        [sys.executable, "-c", CHILD],
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "KEEP": "1" if keep else "0", "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_every_thread_is_niced_unless_zenoh_threads_are_kept():
    base = _run(keep=True)["viewer-pump"] - 5
    everything = _run(keep=False)
    assert everything["rx-0"] == everything["viewer-pump"] == base + 5
    kept = _run(keep=True)
    assert kept["rx-0"] == base and kept["viewer-pump"] == base + 5
    assert everything["lowered"] == kept["lowered"] + 1


GROUP_CHILD = r"""
import json, os
from shared.priority import lower_session_group

done = lower_session_group(7)
print(json.dumps({"done": done, "group": open("/proc/self/autogroup").read().strip()}))
"""


def _group_child(new_session: bool) -> dict:
    res = subprocess.run(
        [sys.executable, "-c", GROUP_CHILD],
        cwd=REPO,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
        start_new_session=new_session,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def _autogroups_on() -> bool:
    flag = Path("/proc/sys/kernel/sched_autogroup_enabled")
    return Path("/proc/self/autogroup").is_file() and flag.is_file() and flag.read_text() == "1\n"


@pytest.mark.skipif(not _autogroups_on(), reason="needs Linux scheduler autogroups")
def test_the_session_group_is_lowered_only_when_the_viewer_leads_its_session():
    # as the supervisor starts it: the leader of a session of its own, whose group it lowers
    led = _group_child(new_session=True)
    assert led["done"] and led["group"].endswith("nice 7"), led
    # inside someone else's session (a shell's, pytest's here): that group is left alone
    inside = _group_child(new_session=False)
    assert not inside["done"]
    assert inside["group"] == Path("/proc/self/autogroup").read_text().strip()


def test_the_agents_session_niceness_is_validated():
    from services.robot_agent.config import AgentConfig
    from shared.codec import DecodeError

    assert AgentConfig().session_nice == 5
    for bad in (-1, 20):
        with pytest.raises(DecodeError, match="session_nice"):
            AgentConfig(session_nice=bad)
