"""Faults injected into real processes of a running session (real Zenoh on loopback): a robot
killed (SIGKILL) or hung (SIGSTOP), a robot restarted, the fusion center killed and respawned.

Each test runs its own router (so that it can watch the session: the step clock from the
sim's truth messages), a 10 Hz session with a 1000 ms Zenoh lease, and injects the fault once
the session is stepping.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from sessiontools import ROOT, alive, children_of, kill_stray_children, popen_cli

from activesense.runtime import bus
from activesense.runtime import messages as m
from activesense.runtime.summary import by_type, read

LEASE_MS = 1000
RATE = 10.0


def _cmdline(pid: int) -> list[str]:
    try:
        # a process forked by the zygote ends its command line in the zeroed room of the
        # zygote's (activesense.runtime.zygote._set_cmdline): no arguments, dropped
        return Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").decode().split("\0")
    except OSError:
        return []


class Session:
    """A launcher run against the test's router, with the session's step clock watched."""

    def __init__(
        self, tmp: Path, steps: int, scenario="default", env=None, extra=(), hosts=(), quiet=True
    ):
        """``extra``: more arguments of ``activesense run``; ``hosts``: more addresses the
        router listens on (the same port); ``quiet``: no summary table (else in stdout)."""
        self.out = tmp / "session"
        cfg, self.endpoint = bus.router_config(lease_ms=LEASE_MS)
        self.port = int(self.endpoint.rsplit(":", 1)[1])
        if hosts:
            eps = [self.endpoint] + [f"tcp/{h}:{self.port}" for h in hosts]
            cfg.insert_json5("listen/endpoints", json.dumps(eps))
        self.router = zenoh.open(cfg)
        self.watcher = zenoh.open(bus.client_config([self.endpoint]))
        self.steps: queue.Queue = queue.Queue()
        self.alive: queue.Queue = queue.Queue()

        def on_truth(sample):
            try:
                self.steps.put(m.unpack(sample.payload.to_bytes()).step)
            except Exception:  # noqa: BLE001 - a test watcher: ignore what it cannot read
                pass

        self.watcher.declare_subscriber("activesense/*/sim/0/truth", on_truth)
        self.watcher.liveliness().declare_subscriber(
            "activesense/*/alive/**",
            lambda s: self.alive.put(
                (str(s.key_expr), s.kind == zenoh.SampleKind.PUT, time.time_ns())
            ),
            history=True,
        )
        self.proc = popen_cli(
            "run", scenario, "--steps", steps, "--rate", RATE, "--lease-ms", LEASE_MS,
            "--connect", self.endpoint, "--out", self.out, *(["--quiet"] if quiet else []),
            *extra, env=env,
        )  # fmt: skip
        self.stdout = ""

    def wait_step(self, k: int, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            step = self.steps.get(timeout=max(0.1, deadline - time.monotonic()))
            if step >= k:
                return

    def pid_of(self, module: str, ident: str | None = None) -> int:
        for pid in children_of(self.proc.pid):
            cmd = _cmdline(pid)
            if module in cmd and (ident is None or cmd[cmd.index("--id") + 1] == ident):
                return pid
        raise AssertionError(f"no {module} {ident} among the launcher's children")

    def finish(self, timeout: float = 180.0) -> tuple[int, str]:
        try:
            self.stdout, err = self.proc.communicate(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self.watcher.close()
            self.router.close()
        return self.proc.returncode, err

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())

    def wire(self) -> dict:
        return by_type(read(self.out / "session.mcap")["wire"])


def _left_time(events: list[dict], robot: int) -> int:
    return next(e["time_ns"] for e in events if e["robot"] == robot and e["event"] == "left")


def _steps_of(t: dict, typ: str, sender: str) -> set[int]:
    return {k for (s, k) in t.get(typ, {}) if s == sender}


def test_a_killed_robot_is_noticed_within_1s_and_the_session_goes_on(tmp_path):
    K = 60
    t_start = time.time_ns()
    s = Session(tmp_path, K, quiet=False)
    s.wait_step(10)
    pid = s.pid_of("activesense.agents.robot", "1")
    t_kill = time.time_ns()
    os.kill(pid, signal.SIGKILL)
    rc, err = s.finish()
    assert rc == 1, err[-2000:]  # a robot was lost for good: the launcher says so
    assert "robot/1 failed" in err
    summ = s.summary()
    assert summ["steps"] == K
    left = _left_time(summ["membership"], 1)
    print(f"\nrobot 1 SIGKILL: dropped by the session {(left - t_kill) / 1e6:.0f} ms after")
    assert 0 < (left - t_kill) / 1e9 < 1.0, (left - t_kill) / 1e9
    t = s.wire()
    k_left = next(e["step"] for e in summ["membership"] if e["event"] == "left")
    # the printed table says who left, at which step and when; and which process failed
    rows = dict(re.findall(r"^\s*(\S.*?)\s{2,}(\S.*)$", s.stdout, re.M))
    row = rows["robot 1 left"]
    assert row.startswith(f"at step {k_left}, "), (row, s.stdout)
    secs = float(row.split(", ")[1].split()[0])  # seconds after the launcher's start
    assert 0 < secs <= (left - t_start) / 1e9, (row, (left - t_start) / 1e9)
    assert rows["robot/1 failed"].startswith(f"exit {-signal.SIGKILL}, "), rows
    # the others command every step; robot 1 none after it left
    for r in ("robot/0", "robot/2"):
        assert _steps_of(t, "command", r) == set(range(K))
    assert max(_steps_of(t, "command", "robot/1")) <= k_left
    # the CL update goes on every step, with robot 1's block kept (not propagated)
    assert _steps_of(t, "posterior", "fusion/0") == set(range(K))
    # the ring goes on without it: from the next step on, rings of robots 0 and 2 that end
    later = {k: e[0].msg for (snd, k), e in t["target_belief"].items() if k > k_left + 1}
    assert later and all(list(b.order) == [0, 2] for b in later.values())
    finals = _steps_of(t, "proposal", "robot/2")
    assert {k for k in later if k in finals} == set(later)


def test_a_hung_robot_is_noticed_within_2s(tmp_path):
    K = 70
    s = Session(tmp_path, K)
    s.wait_step(10)
    pid = s.pid_of("activesense.agents.robot", "2")
    t_stop = time.time_ns()
    os.kill(pid, signal.SIGSTOP)
    try:
        s.wait_step(40)
    finally:
        os.kill(pid, signal.SIGCONT)
    rc, err = s.finish()
    summ = s.summary()
    assert summ["steps"] == K, err[-2000:]
    left = _left_time(summ["membership"], 2)
    assert 0 < (left - t_stop) / 1e9 < 2.0, (left - t_stop) / 1e9
    t = s.wire()
    for r in ("robot/0", "robot/1"):
        assert _steps_of(t, "command", r) == set(range(K))
    assert _steps_of(t, "posterior", "fusion/0") == set(range(K))


def test_a_restarted_robot_rejoins_from_the_fusion_estimate(tmp_path):
    K = 200  # 20 s at 10 Hz: time for the new process to start (imports, kernels) and rejoin
    s = Session(tmp_path, K)
    s.wait_step(10)
    pid = s.pid_of("activesense.agents.robot", "1")
    argv = _cmdline(pid)
    os.kill(pid, signal.SIGKILL)
    s.wait_step(15)
    env = dict(os.environ, ACTIVESENSE_RESTARTS="1")
    log = open(tmp_path / "restarted.log", "wb")
    new = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        rc, err = s.finish()
        new.wait(timeout=60)
    finally:
        if alive(new.pid):
            new.kill()
        log.close()
    assert new.returncode == 0, (tmp_path / "restarted.log").read_text()[-2000:]
    summ = s.summary()
    ev = [(e["robot"], e["event"]) for e in summ["membership"]]
    assert (1, "left") in ev and (1, "joined") in ev, ev
    k_join = next(e["step"] for e in summ["membership"] if e["event"] == "joined")
    t = s.wire()
    cmds = _steps_of(t, "command", "robot/1")
    assert set(range(k_join + 1, K)) <= cmds  # commands again every step after it joined
    # it started from the fusion center's posterior: its first reported pose after the
    # restart is that posterior propagated by one step of odometry, close to the fused one
    k1 = min(k for k in _steps_of(t, "robot_report", "robot/1") if k > 15)
    post = t["posterior"][("fusion/0", k1 - 1)][0].msg
    state = t["robot_report"][("robot/1", k1)][0].msg
    assert np.hypot(*(state.pose[:2] - post.x[1, :2])) < 1.0
    # and it is back in the ring
    late = [e[0].msg for (snd, k), e in t["target_belief"].items() if k > k_join + 2]
    assert late and all(1 in list(b.order) for b in late)


def test_a_killed_fusion_center_is_respawned_and_resumes_from_its_checkpoint(tmp_path):
    K = 60
    scn = (ROOT / "activesense" / "scenarios" / "default.toml").read_text()
    scn = scn.replace("step_timeout = 5.0", "step_timeout = 30.0")
    assert "step_timeout = 30.0" in scn
    path = tmp_path / "slow_deadline.toml"
    path.write_text(scn)
    s = Session(tmp_path, K, scenario=str(path))
    s.wait_step(10)
    os.kill(s.pid_of("activesense.fusion.center"), signal.SIGKILL)
    rc, err = s.finish()
    assert rc == 0, err[-3000:]
    summ = s.summary()
    ev = [(e["process"], e["event"]) for e in summ["processes"]]
    assert ("fusion", "failed") in ev and ("fusion", "respawned (1)") in ev, ev
    log = (s.out / "logs" / "fusion.log").read_text()
    assert "restarted from the checkpoint of step" in log
    t = s.wire()
    # no step lost: a posterior and a target belief at every step, commands of every robot
    assert _steps_of(t, "posterior", "fusion/0") >= set(range(K))
    assert _steps_of(t, "target_belief", "fusion/0") >= set(range(K))
    for r in ("robot/0", "robot/1", "robot/2"):
        assert _steps_of(t, "command", r) == set(range(K))
    assert np.isfinite(summ["target_rmse"])


_no_stray_processes = pytest.fixture(autouse=True)(kill_stray_children)


if sys.platform != "linux":  # pragma: no cover
    pytest.skip("process faults need Linux", allow_module_level=True)
