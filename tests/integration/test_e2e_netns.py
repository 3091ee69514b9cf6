"""A link cut between hosts: robot 1 runs on a "host" of its own (a network namespace with a
veth link to the router's host), started by a second launcher with ``--only robot/1`` in the
same session; the link goes down for 2 s mid-session.

The cut-off robot holds its position (its hardware gets no command), the others go on, and
it rejoins when the link returns. Needs root and iproute2 (skipped otherwise). tc netem (delay
and loss) is not in this machine's kernel ("Specified qdisc kind is unknown"), so the link is
only cut here; test_e2e_degraded.py degrades it with the test tree's emulator (linkemu.py).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest
from sessiontools import ROOT
from test_e2e_faults import Session, _steps_of

from activesense.runtime.summary import by_type, read

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2"
)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def netns():
    """A namespace ``ns`` with a veth link: host side 10.231.N.1, namespace side 10.231.N.2."""
    tag = uuid.uuid4().hex[:6]
    ns, host_if, ns_if = f"as{tag}", f"ash{tag}", f"asn{tag}"
    n = int(tag[:2], 16) % 250 + 1
    host_ip, ns_ip = f"10.231.{n}.1", f"10.231.{n}.2"
    _ip("netns", "add", ns)
    try:
        _ip("link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        _ip("link", "set", ns_if, "netns", ns)
        _ip("addr", "add", f"{host_ip}/30", "dev", host_if)
        _ip("link", "set", host_if, "up")
        _ip("netns", "exec", ns, "ip", "addr", "add", f"{ns_ip}/30", "dev", ns_if)
        _ip("netns", "exec", ns, "ip", "link", "set", ns_if, "up")
        _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
        yield ns, host_if, host_ip
    finally:
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_a_cut_link_holds_the_robot_and_it_rejoins(tmp_path, netns):
    ns, host_if, host_ip = netns
    K, sid = 90, "netns" + uuid.uuid4().hex[:6]
    # the router listens on loopback and on the veth link (the robot's host reaches it there)
    s = Session(tmp_path, K, extra=["--skip", "robot/1", "--session", sid], hosts=[host_ip])
    remote = subprocess.Popen(
        ["ip", "netns", "exec", ns, sys.executable, "-P", "-m", "activesense.launch_scripts.cli",
         "run",
         "default", "--only", "robot/1", "--session", sid, "--steps", str(K), "--rate", "10",
         "--lease-ms", "1000", "--connect", f"tcp/{host_ip}:{s.port}",
         "--out", str(tmp_path / "remote"), "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        s.wait_step(15)
        _ip("link", "set", host_if, "down")
        time.sleep(2.0)
        _ip("link", "set", host_if, "up")
        rc, err = s.finish()
        _, rerr = remote.communicate(timeout=120)
    finally:
        if remote.poll() is None:
            remote.kill()
    assert rc == 0, err[-2000:]
    assert remote.returncode == 0, rerr[-2000:]
    summ = s.summary()
    ev = [(e["robot"], e["event"], e["step"]) for e in summ["membership"]]
    left = [k for r, e, k in ev if r == 1 and e == "left"]
    joined = [k for r, e, k in ev if r == 1 and e == "joined"]
    assert left and joined and joined[-1] > left[0], ev
    t = by_type(read(s.out / "session.mcap")["wire"])
    for r in ("robot/0", "robot/2"):  # the others went on, every step
        assert _steps_of(t, "command", r) == set(range(K))
    cmds = _steps_of(t, "command", "robot/1")
    gap = set(range(left[0] + 1, joined[-1])) - cmds
    assert gap, "robot 1 commanded through the cut?"
    assert set(range(joined[-1] + 2, K)) <= cmds  # back: it commands every step again
    # it held its position while cut off: its true pose barely moved over the gap
    truth = {k: e[0].msg for (snd, k), e in t["truth"].items()}
    a, b = min(gap), max(gap) + 1
    moved = np.hypot(*(truth[b].poses[1, :2] - truth[a].poses[1, :2]))
    v_max, dt = 1.0, 0.5
    assert moved < 0.25 * v_max * dt * (b - a), moved
    # and it is back in the ring
    late = [e[0].msg for (snd, k), e in t["target_belief"].items() if k > joined[-1] + 2]
    assert late and all(1 in list(bel.order) for bel in late)
