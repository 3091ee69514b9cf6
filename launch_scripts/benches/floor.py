"""The transport floor of a session: the step protocol's messages over Zenoh with no work.

``activesense bench runtime`` runs it beside every distributed session: the same processes (a
sim, a fusion center, one per robot, a niced recorder that takes in everything), the same
Zenoh configuration (peers of an embedded router on 127.0.0.1, :mod:`activesense.runtime.bus`),
the same messages in the same order (the sensing of each robot, a report each, the target
belief with every robot's pose posterior (or the poses alone, in a session without a target) to
the robots and the joint posterior to the recorder, one ring turn per robot per sweep addressed
to the next, the final turn to all, one command each), with each stream's payload as large as
the session's own (median bytes, from its MCAP) and each step as many sweeps as the session's
ring made at that step, but no numerics, no validation and no logging: a process only waits for
its messages and publishes bytes. Its per-step latency, measured like the session's (sim step
start to every command in), is what the transport and the processes' wake-ups cost by
themselves on the machine: the part of a step the runtime's own code cannot remove.

Every floor process is built on the session processes' skeleton
(:func:`activesense.runtime.process.run_main`, :class:`~activesense.runtime.process.Context`,
:class:`~activesense.runtime.process.ProcessConfig`, as ``agents/robot.py``): the same flags,
logging, signal handling, death with the launcher, bus (a peer of the router, publishers with
the same congestion control) and frozen garbage-collector generations.

    python -m activesense.launch_scripts.benches.floor --scenario S.json --session ID --id NAME \\
        --connect ENDPOINT --mode peer --out DIR   (spawned by :func:`run`)
"""

from __future__ import annotations

import json
import os
import queue
import struct
import subprocess
import sys
import time
from pathlib import Path

from activesense.runtime import bus as busmod
from activesense.runtime import zygote

#: the streams of the protocol (see :func:`stream_of`)
STREAMS = (
    "truth", "sensing", "report", "belief",
    "poses", "posterior", "turn", "final", "command",
)  # fmt: skip
#: steps at the start left out of the statistics (links and caches warming up)
WARMUP_STEPS = 5
_HEAD = struct.Struct("<q")  # the step number, first in every payload


def session_profile(mcap_path) -> dict:
    """Median payload bytes per stream (:func:`stream_of`) and the ring's sweeps per step, from
    a session's MCAP; ``counts``: its messages per stream before its last step's end."""
    import numpy as np
    from mcap.reader import make_reader

    from activesense.runtime import messages as m

    sizes: dict[str, list[int]] = {s: [] for s in STREAMS}
    sweeps, wire = None, []
    with open(mcap_path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages():
            if not channel.topic.startswith("activesense/"):
                continue
            try:
                env = m.unpack_header(msg.data)
            except m.MessageError:
                continue
            if env.type == "stats" and env.sender == "fusion/0":
                sweeps = [int(x) for x in m.unpack(msg.data).msg.sweeps]
            stream = stream_of(channel.topic)
            if stream is not None:
                sizes[stream].append(len(msg.data))
                wire.append((stream, env.step))
    steps = len(sweeps or [])
    counts: dict[str, int] = {}
    for stream, k in wire:
        if k < steps:  # not the sim's closing truth
            counts[stream] = counts.get(stream, 0) + 1
    med = {s: int(np.median(v)) if v else 64 for s, v in sizes.items()}
    return {"sizes": med, "sweeps": sweeps or [], "counts": counts}


def _payload(step: int, size: int) -> bytes:
    return _HEAD.pack(step) + bytes(max(0, size - _HEAD.size))


def _step_of(payload: bytes) -> int:
    return _HEAD.unpack_from(payload)[0]


class _Node:
    """One skeleton process: the bus of its :class:`~activesense.runtime.process.Context` (a
    Zenoh peer, as a session's processes are), the session's inbox (:class:`~activesense.
    runtime.bus.Inbox`, the same hand-over from Zenoh's thread) and the bus's publishers."""

    def __init__(self, spec: dict, name: str, keys: list[str], ctx):
        self.ctx = ctx
        self.bus = ctx.bus
        self.session = ctx.bus.session
        self.prefix = f"activesense-floor/{spec['session']}"
        self.inbox = busmod.Inbox()
        self.kept: list[tuple[str, int]] = []
        for k in keys:
            self.bus.inbox(f"{self.prefix}/{k}", self.inbox)
        self.received = 0  # samples taken from the inbox (deliveries to this process)
        ctx.announce()  # the garbage collector's generations frozen, as a session's process
        self.bus.token(f"{self.prefix}/alive/{name}")

    def put(self, key: str, step: int, size: int) -> None:
        self.bus.publish(f"{self.prefix}/{key}", _payload(step, size))

    def declare(self, keys: list[str]) -> None:
        """Its publishers, declared before the first step (as a session's processes do)."""
        self.bus.declare(f"{self.prefix}/{k}" for k in keys)

    def wait(self, step: int, match) -> str:
        """The key of the next message of ``step`` whose key ``match``es (later ones kept)."""
        for j, (k, s) in enumerate(self.kept):
            if s == step and match(k):
                del self.kept[j]
                return k
        while True:
            item = self.inbox.get(time.monotonic() + 30.0)
            if item is None:
                raise queue.Empty(f"floor: no message of step {step} in 30 s")
            k, p = item
            self.received += 1
            s = _step_of(p)
            if s == step and match(k):
                return k
            if s >= step:
                self.kept.append((k, s))

    def wait_up(self, n: int, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(list(self.session.liveliness().get(f"{self.prefix}/alive/*", timeout=1.0))) >= n:
                return
            time.sleep(0.05)
        raise RuntimeError(f"floor: fewer than {n} processes up after {timeout} s")

    def close(self, spec: dict | None = None, name: str = "") -> None:
        """Write this process's deliveries (the bench's CPU per delivered message); the bus
        closes with the process's Context."""
        if spec is not None:
            Path(spec["result"]).with_name(f"floor_received_{name}.json").write_text(
                json.dumps({"received": self.received})
            )


def _sim(spec: dict, ctx) -> None:
    M, sz, steps = spec["robots"], spec["sizes"], spec["steps"]
    node = _Node(spec, "sim", [f"robot/{i}/command" for i in range(M)], ctx)
    node.declare(["sim/0/truth"] + [f"hw/{i}/sensing" for i in range(M)])
    node.wait_up(M + 3)
    period = 1.0 / spec["rate"] if spec.get("rate") else 0.0
    lat = []
    t_start = time.perf_counter() + 0.1
    for k in range(steps):
        if period:
            tick = t_start + k * period
            while (now := time.perf_counter()) < tick:
                time.sleep(min(0.01, tick - now))
        t0 = time.perf_counter()
        node.put("sim/0/truth", k, sz["truth"])
        for i in range(M):
            node.put(f"hw/{i}/sensing", k, sz["sensing"])
        for _ in range(M):
            node.wait(k, lambda key: key.endswith("/command"))
        lat.append(time.perf_counter() - t0)
    node.put("sim/0/truth", steps, sz["truth"])  # closing truth, as the session's sim sends
    Path(spec["result"]).write_text(json.dumps({"latency_s": lat}))
    node.close(spec, "sim")


def _fusion(spec: dict, ctx) -> None:
    M, sz = spec["robots"], spec["sizes"]
    node = _Node(spec, "fusion", ["robot/*/report", "robot/*/proposal"], ctx)
    to_robots, size = ("target", sz["belief"]) if spec["target"] else ("poses", sz["poses"])
    node.declare([f"fusion/0/{to_robots}", "fusion/0/posterior"])
    node.wait_up(M + 3)
    for k in range(spec["steps"]):
        for _ in range(M):
            node.wait(k, lambda key: key.endswith("/report"))
        node.put(f"fusion/0/{to_robots}", k, size)
        node.put("fusion/0/posterior", k, sz["posterior"])
        if spec["sweeps"][k]:
            node.wait(k, lambda key: key.endswith("/proposal"))
    node.close(spec, "fusion")


def _robot(spec: dict, i: int, ctx) -> None:
    M, sz = spec["robots"], spec["sizes"]
    to_robots = "fusion/0/target" if spec["target"] else "fusion/0/poses"
    keys = [f"hw/{i}/sensing", to_robots]
    keys += [f"robot/*/turn-{i}", "robot/*/proposal"]
    node = _Node(spec, f"robot-{i}", keys, ctx)
    nxt = (i + 1) % M
    streams = ("report", "proposal", "command", f"turn-{nxt}")
    node.declare([f"robot/{i}/{s}" for s in streams])
    node.wait_up(M + 3)
    for k in range(spec["steps"]):
        sweeps = spec["sweeps"][k]
        node.wait(k, lambda key: key.endswith(f"hw/{i}/sensing"))
        node.put(f"robot/{i}/report", k, sz["report"])
        node.wait(k, lambda key: key.endswith(to_robots))
        final = sweeps * M - 1  # the last turn: the ring's last robot at the last sweep
        for t in range(i, sweeps * M, M):  # turn t of the ring is robot t mod M's
            if t > 0:  # the turn before comes from the predecessor
                node.wait(k, lambda key: key.endswith(f"/turn-{i}"))
            if t == final:
                node.put(f"robot/{i}/proposal", k, sz["final"])
            else:
                node.put(f"robot/{i}/turn-{nxt}", k, sz["turn"])
        if sweeps and i != M - 1:  # the final turn (the ring's end), unless it was this robot's
            node.wait(k, lambda key: key.endswith("/proposal"))
        node.put(f"robot/{i}/command", k, sz["command"])
    node.close(spec, f"robot-{i}")


def stream_of(key: str) -> str | None:
    """The stream of the protocol a key ``.../<role>/<id>/<stream>`` is on (None: another)."""
    parts = key.split("/")
    if len(parts) < 3:
        return None
    role, stream = parts[-3], parts[-1]
    if stream.startswith("turn-"):
        return "turn"
    return {
        ("sim", "truth"): "truth",
        ("hw", "sensing"): "sensing",
        ("robot", "report"): "report",
        ("fusion", "target"): "belief",
        ("fusion", "poses"): "poses",
        ("fusion", "posterior"): "posterior",
        ("robot", "proposal"): "final",
        ("robot", "command"): "command",
    }.get((role, stream))


def _recorder(spec: dict, ctx) -> None:
    """Takes in everything (as the session's recorder, niced alike) and counts it by stream."""
    from activesense.runtime.bus import BATCH_TICK_S

    os.nice(10)
    M, last = spec["robots"], spec["steps"] - 1
    node = _Node(spec, "recorder", [], ctx)
    # as the session's recorder takes them: a FIFO channel emptied every BATCH_TICK_S
    box = node.bus.batches(f"{node.prefix}/**", 20_000)
    node.wait_up(M + 3)
    counts: dict[str | None, int] = {}  # None: a key of no stream of the protocol
    last_commands = 0
    posterior_in = False
    idle_since = time.monotonic()
    while last_commands < M or not posterior_in:  # up to the last step's commands
        batch = box.take()
        if not batch:
            if time.monotonic() - idle_since > 60.0:
                raise RuntimeError("floor recorder: nothing for 60 s")
            time.sleep(BATCH_TICK_S)
            continue
        idle_since = time.monotonic()
        for key, p in batch:
            node.received += 1
            if _step_of(p) > last:  # the sim's closing truth: not a step's message
                continue
            stream = stream_of(key)
            counts[stream] = counts.get(stream, 0) + 1
            if _step_of(p) == last:
                last_commands += stream == "command"
                posterior_in |= stream == "posterior"
    Path(spec["result"]).with_name("floor_counts.json").write_text(json.dumps(counts))
    node.close(spec, "recorder")


#: the floor's CPU per step per process (written by :func:`run` beside its other files)
CPU_FILE = "floor_cpu.json"


def _cpu_probe(router, spec: dict, names: list[str], procs):
    """CPU of the floor's processes (and of this one, the router's) between the truth of step
    WARMUP_STEPS and the closing truth, as the launcher measures a session's."""
    if spec["steps"] <= 2 * WARMUP_STEPS:
        return None
    from activesense.runtime import cpu

    def pids() -> dict[str, int]:  # at each snapshot: ``procs`` fills after the probe starts
        out = {_kind_name(n): p.pid for n, p in zip(names, procs, strict=False)}
        out["launcher"] = os.getpid()
        return out

    key = f"activesense-floor/{spec['session']}/sim/0/truth"
    return cpu.CpuProbe(router, key, _step_of, pids, WARMUP_STEPS, spec["steps"])


def _kind_name(name: str) -> str:
    """A floor process's name as the session's (``robot-3`` -> ``robot/3``)."""
    return name.replace("-", "/", 1) if name.startswith("robot-") else name


def run(robots: int, steps: int, profile: dict, out: Path, rate: float | None = None):
    """Per-step latency (s, a list) of the skeleton with ``robots`` robots for ``steps`` steps
    (payload sizes and sweeps per step from :func:`session_profile`; ``rate`` Hz: real time,
    else back to back)."""
    import zenoh

    from activesense.runtime import bus as busmod

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sweeps = list(profile["sweeps"])[:steps]
    fill = max(sweeps) if sweeps else 2
    sweeps += [fill] * (steps - len(sweeps))
    cfg, endpoint = busmod.router_config(gossip=True)
    spec = {
        "session": f"floor{os.getpid()}",
        "endpoint": endpoint,
        "robots": int(robots),
        "steps": int(steps),
        "sizes": profile["sizes"],
        "sweeps": sweeps,
        # what the fusion center sends the robots: the belief (with the poses), or the poses
        "target": "belief" in profile.get("counts", {"belief": 1}),
        "rate": rate,
        "result": str(out / "floor_result.json"),
    }
    spec_path = out / SPEC_FILE
    spec_path.write_text(json.dumps(spec))
    from activesense.runtime import scenario as scmod
    from activesense.runtime.process import LAUNCHER_PID_ENV

    # the scenario every process's Context loads (the floor's numbers are in its spec)
    scn_path = scmod.save_json(
        scmod.Scenario().with_overrides(steps=int(steps), robots_count=int(robots)),
        out / "floor_scenario.json",
    )
    names = ["recorder", "fusion", "sim"] + [f"robot-{i}" for i in range(robots)]
    logs = [open(out / f"floor_{n}.log", "wb") for n in names]  # noqa: SIM115 (closed below)
    argv = [sys.executable, "-P", "-m", "activesense.launch_scripts.benches.floor",
            "--scenario", str(scn_path),
            "--session", spec["session"], "--connect", endpoint, "--mode", "peer",
            "--out", str(out)]  # fmt: skip
    env = dict(os.environ, **{LAUNCHER_PID_ENV: str(os.getpid())})  # as the launcher's children
    # forked from a zygote as a session's processes are (activesense.runtime.zygote), or each
    # spawned on its own as theirs are when it is off
    zyg = zygote.start(scn_path, ["activesense.launch_scripts.benches.floor"], out)
    with zenoh.open(cfg) as router:
        procs: list[subprocess.Popen | zygote.Forked] = []
        # listening before the processes start (forked warm, they are quick to step 5)
        probe = _cpu_probe(router, spec, names, procs)
        for n, log in zip(names, logs, strict=True):
            if zyg is not None:
                procs.append(zyg.spawn(argv + ["--id", n], env, None, log.name, name=f"floor-{n}"))
            else:
                procs.append(
                    subprocess.Popen(
                        argv + ["--id", n], stdout=subprocess.DEVNULL, stderr=log, env=env
                    )
                )
        try:
            limit = 120 + steps * 1.0
            for p in procs:
                p.wait(timeout=limit)
        finally:
            if probe is not None:
                probe.close()
                if probe.result() is not None:
                    received = 0
                    for n in names:
                        f = out / f"floor_received_{n}.json"
                        if f.exists():
                            received += json.loads(f.read_text())["received"]
                    cpu = dict(probe.result(), received=received, total_steps=int(steps))
                    (out / CPU_FILE).write_text(json.dumps(cpu))
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
            for log in logs:
                log.close()
            if zyg is not None:
                zyg.close()
    bad = [n for n, p in zip(names, procs, strict=True) if p.returncode != 0]
    if bad:
        raise RuntimeError(f"floor: {bad} failed, see {out}/floor_*.log")
    lat = json.loads(Path(spec["result"]).read_text())["latency_s"]
    return lat[WARMUP_STEPS:] if len(lat) > 2 * WARMUP_STEPS else lat


#: the floor's specification (sizes, sweeps, steps), written by :func:`run` into its folder
SPEC_FILE = "floor_spec.json"


def main(config) -> None:
    """One floor process: ``config.ident`` its name (``sim``, ``fusion``, ``recorder``,
    ``robot-I``), ``config.out`` the folder of the floor's :data:`SPEC_FILE`; the same process
    skeleton as a session's (:func:`activesense.runtime.process.run_main`, :class:`Context`)."""
    from activesense.runtime.process import Context

    name = config.ident
    spec = json.loads((Path(config.out) / SPEC_FILE).read_text())
    role = name.split("-", 1)[0]
    if role not in ("sim", "fusion", "recorder", "robot"):
        raise SystemExit(f"floor: unknown process {name!r}")
    with Context(role, config) as ctx:
        if role == "sim":
            _sim(spec, ctx)
        elif role == "fusion":
            _fusion(spec, ctx)
        elif role == "recorder":
            _recorder(spec, ctx)
        else:
            _robot(spec, int(name.split("-", 1)[1]), ctx)


if __name__ == "__main__":
    from activesense.runtime.process import run_main

    run_main(main, "ActiveSense transport floor process (activesense bench runtime)")
