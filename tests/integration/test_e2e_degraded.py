"""Degraded links, not only cut: robot 1 on a host of its own (a network namespace, its own
launcher with ``--only robot/1`` in the same ``--session``), its link to the router's host
50 ms slower (+-10 ms jitter, each way), losing 5 % of its segments, or limited to 64 kbit/s
(:mod:`linkemu`: a TCP relay for delay, jitter and loss; ``tbf`` for the rate).

Each session (40 steps at 10 Hz, lease 1000 ms) must complete on both hosts (exit 0,
summary.json), within a bounded wall time (nothing deadlocks), with robot 1's slow steps
counted (the sim's late steps and timeouts, the membership) and its estimates consistent: the
target and CL errors within a small factor of the same scenario run in one process.

The figures of each case are written to ``DIR/degraded.json`` and printed (``pytest -s``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid

import linkemu
import numpy as np
import pytest
from sessiontools import ROOT, run_cli
from test_e2e_faults import LEASE_MS, RATE, Session, _steps_of

from activesense.runtime.summary import by_type, read

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(not linkemu.available(), reason="needs root, iproute2 and tc"),
]

K = 40
#: bound of a session's wall time, s (a clean one takes ~15 s here, a degraded one < 40 s)
WALL_S = 150.0
#: how far a degraded session's errors may be from the in-process reference's
ERR_FACTOR, ERR_SLACK = 3.0, 0.05


@pytest.fixture
def host():
    h = linkemu.Host()
    try:
        yield h
    finally:
        h.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The same scenario in one process (no Zenoh, no link): its summary and its commands,
    which a distributed session equals when no wait of it ran out (test_e2e_session)."""
    out = tmp_path_factory.mktemp("reference") / "inprocess"
    r = run_cli("run", "default", "--steps", K, "--inprocess", "--out", out, "--quiet",
                timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    t = by_type(read(out / "session.mcap", types=("command",), viz=False)["wire"])
    summary = json.loads((out / "summary.json").read_text())
    return {"summary": summary, "commands": _commands(t)}


def _commands(t: dict) -> dict:
    return {key: es[0].msg.position for key, es in t["command"].items()}


class _Relay:
    """linkemu's relay as its own process (in this namespace), from ``listen`` to ``to``."""

    def __init__(self, listen: str, to: str, args: list[str]):
        self.proc = subprocess.Popen(
            [sys.executable, str(ROOT / "tests/integration/linkemu.py"), "--listen", listen,
             "--to", to, *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stdout is not None and self.proc.stderr is not None
        line = self.proc.stdout.readline()  # blocks until it listens (or dies: "")
        assert line.startswith("listening "), self.proc.stderr.read()
        self.address = line.split()[1]

    def close(self) -> dict:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return {}
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else {}


def _run(tmp_path, host: linkemu.Host, relay_args=None, rate=None) -> dict:
    """One session, robot 1 behind the degraded link; returns its figures."""
    sid = "deg" + uuid.uuid4().hex[:6]
    s = Session(tmp_path, K, extra=["--skip", "robot/1", "--session", sid], hosts=[host.host_ip])
    relay, remote = None, None
    fig: dict = {}
    try:
        if relay_args is not None:  # the relay listens on the link, relays to the router
            relay = _Relay(f"{host.host_ip}:0", f"127.0.0.1:{s.port}", relay_args)
            endpoint = f"tcp/{relay.address}"
        else:
            endpoint = f"tcp/{host.host_ip}:{s.port}"
        if rate is not None:
            host.rate_limit(rate)
        t0 = time.monotonic()
        remote = subprocess.Popen(
            host.exec([sys.executable, "-P", "-m", "activesense.launch_scripts.cli",
                "run", "default", "--only",
                       "robot/1", "--session", sid, "--steps", str(K), "--rate", str(RATE),
                       "--lease-ms", str(LEASE_MS), "--connect", endpoint,
                       "--out", str(tmp_path / "remote"), "--quiet"]),
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        rc, err = s.finish(timeout=WALL_S)
        _, rerr = remote.communicate(timeout=60)
        fig["wall_s"] = round(time.monotonic() - t0, 1)
    finally:
        if remote is not None and remote.poll() is None:
            remote.kill()
            remote.wait()
        if relay is not None:
            fig["relay"] = relay.close()
        if rate is not None:
            fig["tbf"] = {
                "to_robot": linkemu.qdisc_stats(host.host_if),
                "from_robot": linkemu.qdisc_stats(host.ns_if, ns=host.name),
            }
    assert rc == 0, err[-3000:]
    assert remote.returncode == 0, rerr[-3000:]
    summ = s.summary()
    t = s.wire()
    sim = summ["messages"]["sim/0"]
    fig.update(
        steps=summ["steps"],
        late_steps=summ["late_steps"],
        sim_timeouts=sim["timeouts"],
        robot1_timeouts=summ["messages"]["robot/1"]["timeouts"],
        robot1_commanded=len(_steps_of(t, "command", "robot/1")),
        membership=[(e["robot"], e["event"], e["step"]) for e in summ.get("membership", [])],
        latency_ms={k: round(v, 1) for k, v in summ["latency_ms"].items()},
        target_rmse=round(summ["target_rmse"], 4),
        cl_rmse={i: round(v, 4) for i, v in summ["cl_rmse"].items()},
    )
    return {"fig": fig, "summary": summ, "wire": t, "dir": tmp_path}


def _check(res: dict, reference: dict) -> dict:
    """What every degraded session holds to; returns its figures."""
    fig, summ, t = res["fig"], res["summary"], res["wire"]
    ref = reference["summary"]
    assert summ["steps"] == K
    assert fig["wall_s"] < WALL_S
    for r in ("robot/0", "robot/2"):  # the robots on the router's host: every step
        assert _steps_of(t, "command", r) == set(range(K))
    # robot 1's steps are all accounted for: commanded, or a step the sim timed out on it
    assert fig["robot1_commanded"] + fig["sim_timeouts"] >= K, fig
    left = [m for m in fig["membership"] if m[0] == 1 and m[1] == "left"]
    assert len(left) <= 1 and fig["robot1_commanded"] >= K // 2, fig  # it stayed in
    # consistent estimates: near the reference's errors
    assert summ["target_rmse"] <= ERR_FACTOR * ref["target_rmse"] + ERR_SLACK, fig
    for i, e in ref["cl_rmse"].items():
        assert summ["cl_rmse"][i] <= ERR_FACTOR * e + ERR_SLACK, (i, fig)
    if fig["sim_timeouts"] == 0 and fig["robot1_timeouts"] == 0 and not fig["membership"]:
        # nobody waited in vain: the lockstep makes it the in-process session, command for
        # command (slower, not different)
        got = _commands(t)
        assert set(got) == set(reference["commands"])
        for key, pos in reference["commands"].items():
            np.testing.assert_allclose(got[key], pos, rtol=0, atol=1e-9, err_msg=str(key))
        fig["equals_inprocess"] = True
    (res["dir"] / "degraded.json").write_text(json.dumps(fig, indent=1))
    print(json.dumps(fig))
    return fig


def test_a_clean_link_for_comparison(tmp_path, host, reference):
    """The same two hosts, the link as it is (a veth): the figures the others are read by."""
    fig = _check(_run(tmp_path, host), reference)
    assert fig["equals_inprocess"]


def test_a_50ms_link_makes_late_steps_not_a_stall(tmp_path, host, reference):
    res = _run(tmp_path, host, relay_args=["--delay-ms", "50", "--jitter-ms", "10", "--seed", "1"])
    fig = _check(res, reference)
    # every ring turn and command through robot 1 costs a round trip: the steps run late
    assert fig["late_steps"] >= K // 2, fig
    assert fig["latency_ms"]["median"] > 100.0, fig
    assert fig["relay"]["connections"] >= 1 and fig["relay"]["lost"] == 0


def test_a_5pct_lossy_link_holds_steps_back_and_completes(tmp_path, host, reference):
    res = _run(tmp_path, host, relay_args=["--loss", "0.05", "--seed", "2"])
    fig = _check(res, reference)
    assert fig["relay"]["lost"] > 0, fig  # losses happened, each held the link ~200 ms
    assert fig["latency_ms"]["max"] >= 1e3 * linkemu.RTO_MIN, fig


def test_a_64kbit_link_completes(tmp_path, host, reference):
    res = _run(tmp_path, host, rate="64kbit")
    fig = _check(res, reference)
    # the link carried robot 1's traffic at <= 64 kbit/s each way
    tbf = fig["tbf"]
    assert tbf["to_robot"]["bytes"] > 0 and tbf["from_robot"]["bytes"] > 0
    for d in ("to_robot", "from_robot"):
        assert tbf[d]["bytes"] * 8 / fig["wall_s"] <= 64_000 * 1.1, fig


def test_the_relay_delays_in_order_and_holds_lost_segments():
    """The emulator itself, on loopback: delay kept, order kept, losses held back ~RTO."""
    N = 20  # round trips of 4 bytes
    import socket
    import threading

    echo = socket.create_server(("127.0.0.1", 0))

    def serve():
        c, _ = echo.accept()
        with c:
            while data := c.recv(65536):
                c.sendall(data)

    threading.Thread(target=serve, daemon=True).start()
    imp = linkemu.Impairment(delay=0.03, jitter=0.01, loss=0.2, seed=3)
    relay = linkemu.Relay(("127.0.0.1", 0), echo.getsockname()[:2], imp)
    try:
        c = socket.create_connection(relay.address, timeout=10)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        rtts, got = [], b""
        for i in range(N):
            t0 = time.monotonic()
            msg = f"{i:04d}".encode()
            c.sendall(msg)
            while len(got) < 4 * (i + 1):
                got += c.recv(65536)
            rtts.append(time.monotonic() - t0)
        c.close()
    finally:
        relay.close()
        echo.close()
    assert got == b"".join(f"{i:04d}".encode() for i in range(N))  # in order, complete
    assert min(rtts) >= 2 * (0.03 - 0.01) - 1e-3  # each way delayed
    held = [r for r in rtts if r >= linkemu.RTO_MIN + 2 * (0.03 - 0.01) - 1e-3]
    assert held and relay.counters.lost >= len(held) > 0  # losses cost ~an RTO
    assert relay.counters.connections == 1 and relay.counters.bytes == 2 * 4 * N
