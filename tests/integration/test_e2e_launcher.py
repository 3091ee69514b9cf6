"""The launcher: bad scenarios exit 2 before anything starts; no process is left behind on
success, on Ctrl-C, or when a child fails (real processes, real Zenoh on loopback)."""

from __future__ import annotations

import os
import queue
import select
import signal
from pathlib import Path

import pytest
import zenoh
from sessiontools import alive, children_of, popen_cli, run_cli

from activesense.runtime import bus, zygote


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _procs_mentioning(text: str) -> list[int]:
    return [
        int(d.name)
        for d in Path("/proc").iterdir()
        if d.name.isdigit() and text in _cmdline(int(d.name)) and alive(int(d.name))
    ]


@pytest.mark.parametrize(
    "args, named",
    [
        (["--steps", "0"], "--steps 0"),
        (["--robots", "0"], "--robots 0"),
        (["nosuchscenario"], "'<scenario>'"),
    ],
)
def test_bad_arguments_exit_2_naming_the_key(args, named, tmp_path):
    r = run_cli("run", *args, "--out", tmp_path / "o", timeout=60)
    assert r.returncode == 2
    assert named in r.stderr
    assert not (tmp_path / "o").exists()  # nothing started, nothing written


def test_unknown_key_in_a_toml_file_exits_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("steps = 5\n[robots]\ncount = 2\nspeed = 3.0\n")
    r = run_cli("run", p, "--out", tmp_path / "o", timeout=60)
    assert r.returncode == 2 and "'robots.speed'" in r.stderr


def test_success_leaves_no_process_behind(tmp_path):
    out = tmp_path / "ok"
    r = run_cli("run", "cl", "--steps", 4, "--robots", 2, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    assert (out / "session.mcap").exists() and (out / "summary.json").exists()
    assert _procs_mentioning(str(out)) == []


@pytest.fixture
def router():
    """A router of the test's own, so the test can watch the session's liveliness."""
    cfg, endpoint = bus.router_config()
    with zenoh.open(cfg) as r:
        box: queue.Queue = queue.Queue()
        watcher = zenoh.open(bus.client_config([endpoint]))
        try:
            watcher.liveliness().declare_subscriber(
                "activesense/*/alive/**",
                lambda s: box.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
                history=True,
            )
            yield endpoint, box
        finally:
            watcher.close()
        del r


def _wait_alive(box: queue.Queue, members: set[str], timeout: float = 60.0) -> None:
    """Until every ``role/id`` of ``members`` has a liveliness token (queue.Empty at the
    deadline)."""
    up: set[str] = set()
    while not members <= up:
        key, present = box.get(timeout=timeout)
        role_id = "/".join(key.split("/")[3:5])
        if present:
            up.add(role_id)


def _start_long_session(endpoint, box, out):
    p = popen_cli(
        "run", "default", "--steps", 100000, "--connect", endpoint, "--out", out, "--quiet"
    )
    _wait_alive(box, {"sim/0", "fusion/0", "recorder/0", "robot/0", "robot/1", "robot/2"})
    kids = children_of(p.pid)  # and the zygote they were forked from (runtime.zygote)
    procs = [k for k in kids if "activesense.runtime.zygote" not in _cmdline(k)]
    assert len(procs) == 6, [_cmdline(k) for k in kids]  # recorder, fusion, 3 robots, sim
    assert len(kids) - len(procs) == (1 if zygote.enabled() else 0)
    return p, kids


def test_ctrl_c_stops_every_process(router, tmp_path):
    endpoint, box = router
    p, kids = _start_long_session(endpoint, box, tmp_path / "int")
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=60)
    assert rc == 130
    assert [k for k in kids if alive(k)] == []
    assert (tmp_path / "int" / "session.mcap").stat().st_size > 0  # the recorder finished it


def test_a_failed_child_stops_the_session_non_zero(router, tmp_path):
    """The sim has no respawn policy: its failure ends the session (a robot's does not, and
    a fusion center's respawns it: tests/integration/test_e2e_faults.py)."""
    endpoint, box = router
    p, kids = _start_long_session(endpoint, box, tmp_path / "fail")
    sim = next(k for k in kids if "activesense.agents.sim" in _cmdline(k))
    os.kill(sim, signal.SIGKILL)
    rc = p.wait(timeout=60)
    assert rc == 1
    assert "failed" in p.stderr.read()
    assert [k for k in kids if alive(k)] == []


def test_a_killed_launcher_takes_its_children_with_it(router, tmp_path):
    endpoint, box = router
    p, kids = _start_long_session(endpoint, box, tmp_path / "kill")
    p.kill()  # SIGKILL: no chance to stop anything itself
    p.wait(timeout=30)
    # the children got SIGTERM from the kernel (PR_SET_PDEATHSIG): wait on their exits
    for k in kids:
        try:
            fd = os.pidfd_open(k)
        except ProcessLookupError:
            continue  # already gone
        try:
            ready, _, _ = select.select([fd], [], [], 30.0)
            assert ready, f"child {k} ({_cmdline(k)}) still running 30 s after the launcher died"
        finally:
            os.close(fd)
    assert [k for k in kids if alive(k)] == []
