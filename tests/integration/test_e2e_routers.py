"""Several hosts the way Zenoh deploys them: a router per host.

Three hosts (network namespaces on one bridge, :class:`linkemu.Lan`), each with its own
launcher and so its own embedded router, listening on its host's address
(``--router-listen``) and linked to the routers of the hosts before it
(``--router-connect``): a full mesh. One session (``--session``) across them, every process
once (``--only``): host 0 the recorder, the fusion center, the sim and robot 0; host 1 robot 1;
host 2 robot 2. Each host's processes are clients of their own router.

Mid-session host 2's launcher is killed (SIGKILL: its router goes with it, and robot 2 with
its launcher). Hosts 0 and 1 still reach each other over their own link: the session
completes there (exit 0, summary.json), robot 2's departure is in the membership, robots 0
and 1 are commanded at every step. Needs root and iproute2 (skipped otherwise).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import linkemu
import pytest
from sessiontools import ROOT, alive, children_of, run_cli
from test_e2e_faults import _steps_of

from activesense.runtime.summary import by_type, read

K = 60
RATE = 10.0
LEASE_MS = 1000
KILL_AT = 20
#: bound of the session's wall time, s (it takes ~15 s here)
WALL_S = 150.0
ROLES = ["recorder,fusion,sim,robot/0", "robot/1", "robot/2"]

#: a client of one router printing the step of every truth message of the session
_WATCH = """
import sys, threading, zenoh
from activesense.runtime import bus, messages as m
s = zenoh.open(bus.client_config([sys.argv[1]]))
s.declare_subscriber(f"activesense/{sys.argv[2]}/sim/0/truth",
                     lambda x: print(m.unpack_header(x.payload.to_bytes()).step, flush=True))
print("watching", flush=True)
threading.Event().wait()
"""


@pytest.fixture
def lan():
    net = linkemu.Lan(3)
    try:
        yield net
    finally:
        net.close()


class _Lines:
    """The lines of a process's stdout, in a queue (a reader thread)."""

    def __init__(self, proc: subprocess.Popen):
        self.q: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc) -> None:
        for line in proc.stdout:
            self.q.put(line.strip())
        self.q.put(None)

    def wait_for(self, pred, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while True:
            line = self.q.get(timeout=max(0.01, deadline - time.monotonic()))
            assert line is not None, "the watcher ended"
            if pred(line):
                return line


def _launcher(lan: linkemu.Lan, i: int, eps: list[str], sid: str, out) -> subprocess.Popen:
    argv = [sys.executable, "-P", "-m", "activesense.launch_scripts.cli",
        "run", "default", "--steps", str(K),
            "--rate", str(RATE), "--lease-ms", str(LEASE_MS), "--session", sid,
            "--only", ROLES[i], "--router-listen", eps[i], "--out", str(out / f"host{i}"),
            "--quiet"]  # fmt: skip
    for j in range(i):  # each router links to those before it: a full mesh
        argv += ["--router-connect", eps[j]]
    return subprocess.Popen(
        lan.exec(i, argv), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@pytest.mark.netns
@pytest.mark.skipif(not linkemu.available(), reason="needs root, iproute2 and tc")
def _argv(pid: int) -> list[str]:
    """A process's command line (a forked one's ends in the zygote's zeroed room: dropped)."""
    return Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").decode().split("\0")


def test_a_router_per_host_and_one_killed(tmp_path, lan):
    sid = "mesh" + uuid.uuid4().hex[:6]
    hosts = zip(lan.names, lan.ips, strict=True)
    eps = [f"tcp/{ip}:{linkemu.free_port_in(ns, ip)}" for ns, ip in hosts]
    procs: list[subprocess.Popen] = []
    watcher = None
    try:
        t0 = time.monotonic()
        procs = [_launcher(lan, i, eps, sid, tmp_path) for i in range(3)]
        watcher = subprocess.Popen(
            lan.exec(0, [sys.executable, "-P", "-c", _WATCH, eps[0], sid]),
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        lines = _Lines(watcher)
        lines.wait_for(lambda ln: ln == "watching", 60)
        lines.wait_for(lambda ln: ln.isdigit() and int(ln) >= KILL_AT, 120)
        # robot 2 (it dies with its launcher), and the zygote it was forked from
        victims = children_of(procs[2].pid)
        argvs = [_argv(v) for v in victims]
        robots = [a for a in argvs if "activesense.runtime.zygote" not in a]
        assert len(robots) == 1, f"host 2's launcher: not one child but {argvs}"
        argv = robots[0]
        # a client of its own host's router (on loopback), not a peer of the others
        assert argv[argv.index("--connect") + 1].startswith("tcp/127.0.0.1:"), argv
        assert "--mode" not in argv, argv
        t_kill = time.time_ns()
        os.kill(procs[2].pid, signal.SIGKILL)
        procs[2].wait(timeout=10)
        results = [p.communicate(timeout=WALL_S) for p in procs[:2]]
        wall = time.monotonic() - t0
        deadline = time.monotonic() + 10
        while any(alive(p) for p in victims) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(alive(p) for p in victims), "robot 2 outlived its launcher"
    finally:
        for p in [*procs, watcher]:
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    for i, (p, (_, err)) in enumerate(zip(procs[:2], results, strict=True)):
        assert p.returncode == 0, f"host {i}: {err[-3000:]}"
    assert wall < WALL_S
    out = tmp_path / "host0"
    summ = json.loads((out / "summary.json").read_text())
    assert summ["steps"] == K
    ev = [(e["robot"], e["event"], e["step"], e["time_ns"]) for e in summ["membership"]]
    left = [(k, t) for r, e, k, t in ev if r == 2 and e == "left"]
    assert left and not [e for e in ev if e[0] != 2], ev  # robot 2 left, nobody else did
    k_left, t_left = left[0]
    assert KILL_AT <= k_left < K and 0 < (t_left - t_kill) / 1e9 < 3.0, (ev, t_kill)
    t = by_type(read(out / "session.mcap")["wire"])
    for r in ("robot/0", "robot/1"):  # the hosts that still reach each other: every step
        assert _steps_of(t, "command", r) == set(range(K)), r
    cmds2 = _steps_of(t, "command", "robot/2")
    assert set(range(KILL_AT)) <= cmds2 and max(cmds2) <= k_left + 1, sorted(cmds2)
    late = [e[0].msg for (_, k), e in t["target_belief"].items() if k > k_left + 1]
    assert late and all(2 not in list(b.order) for b in late)  # the ring goes on without it
    print(json.dumps({"wall_s": round(wall, 1), "left_at_step": k_left,
                      "noticed_s": round((t_left - t_kill) / 1e9, 3),
                      "late_steps": summ["late_steps"],
                      "sim_timeouts": summ["messages"]["sim/0"]["timeouts"],
                      "target_rmse": round(summ["target_rmse"], 4)}))  # fmt: skip


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["--router-connect", "notanendpoint"], "--router-connect 'notanendpoint'"),
        (["--router-connect", "tcp/10.0.0.2"], "--router-connect 'tcp/10.0.0.2'"),
        (["--router-listen", "tcp/10.0.0.1:0"], "--router-listen 'tcp/10.0.0.1:0': port 0"),
        (["--router-listen", "tcp/10.0.0.300:7447"], "'10.0.0.300' is not an IPv4"),
        (["--router-connect", "foo/10.0.0.2:7447"], "--router-connect 'foo/10.0.0.2:7447'"),
        (["--router-connect", "tcp/10.0.0.2:7447", "--connect", "tcp/127.0.0.1:7447"],
         "--router-connect with --connect"),
        (["--router-listen", "tcp/10.0.0.1:7447", "--secure"], "--router-listen with --secure"),
        (["--router-listen", "tcp/10.0.0.1:7447", "--router-connect", "tcp/10.0.0.1:7447"],
         "this router's own --router-listen"),
    ],
)  # fmt: skip
def test_bad_router_flags_exit_2_before_anything_starts(tmp_path, flags, needle):
    out = tmp_path / "never"
    r = run_cli("run", "default", "--steps", 3, "--out", out, *flags, timeout=60)
    assert r.returncode == 2, r.stderr[-2000:]
    assert needle in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()  # refused before the session folder, before any process


def test_the_router_flags_are_documented():
    r = run_cli("run", "--help", timeout=60)
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert "--router-listen ENDPOINT" in text and "--router-connect ENDPOINT" in text
