"""``activesense run --inprocess``: the same scenario, the same role functions, one process,
no Zenoh. The reference a distributed session is held to.

It writes the same messages on the same keys with the same senders as the processes would
(into session.mcap when a folder is given), so the two logs compare message by message.
Per-step time counts the library calls only (not the encoding nor the log).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from activesense.roles import fusion, ring, robot, sim
from activesense.roles.params import FusionParams, RobotParams, SimParams
from activesense.roles.strategies import Belief, strategy_for
from activesense.roles.warmup import warm_up
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime.mcaplog import SessionLog
from activesense.runtime.scenario import Scenario


class _Wire:
    """Stands in for the bus: counts per sender and writes what would be sent to the log."""

    def __init__(self, session: str, log: SessionLog | None):
        self.session = session
        self.log = log
        self.codecs: dict[str, m.Codec] = {}

    def send(self, sender: str, key: str, msg, step: int) -> None:
        codec = self.codecs.setdefault(sender, m.Codec(self.session, sender))
        payload = codec.encode(msg, step)
        if self.log is not None:
            self.log.record(key, m.unpack(payload), payload, time.time_ns())


def run(scn: Scenario, out: str | Path | None = None, session: str = "inprocess") -> dict:
    """Run ``scn`` in this process; returns per-step latencies (ns), the CPU time of those
    library calls per step (``cpu_ns``, this thread's) and the sweeps.

    With ``out``, writes out/session.mcap with every message the processes would send.
    """
    log = None
    if out is not None:  # self-contained like a distributed session's: the scenario inside
        import json

        from activesense.runtime.scenario import to_dict

        text = json.dumps(to_dict(scn), indent=2) + "\n"
        log = SessionLog(Path(out) / "session.mcap", scenario_json=text)
    wire = _Wire(session, log)
    sid = session
    SIM, FUS = pr.sender(*pr.SIM), pr.sender(*pr.FUSION)
    R = {i: pr.sender("robot", i) for i in scn.robot_ids}
    try:
        for role in ("sim", "fusion", "robot"):  # as every process does before its clock starts
            warm_up(scn, role)
        sp = SimParams.from_scenario(scn)
        rp = RobotParams.from_scenario(scn)
        fp = FusionParams.from_scenario(scn)
        strategy = strategy_for(scn)
        rng = np.random.default_rng(scn.seed)
        replay = sim.recording_of(scn) if strategy.recorded else None
        world = sim.init(sp, rng) if replay is None else sim.recorded_world(replay, 0)
        filters = [robot.init(rp, i) for i in scn.robot_ids]
        fs = fusion.init(fp)
        locals_ = {i: strategy.init_local(i) for i in scn.robot_ids}
        locals_ = {i: f for i, f in locals_.items() if f is not None}
        latency: list[int] = []
        sweeps: list[int] = []
        cpu_ns: list[int] = []
        watch = sim.RangeWatch()
        sim_log = logging.getLogger("activesense.sim.0")  # the sim process's logger
        for k in range(scn.steps):
            spent = cpu = 0
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            if replay is None:
                sensing = sim.sense(sp, world, rng)
            else:
                sensing = sim.recorded_sensing(replay, k, scn.robots.count)
            spent += time.perf_counter_ns() - t0
            cpu += time.thread_time_ns() - c0
            wire.send(SIM, pr.k_truth(sid), pr.truth_msg(world), k)
            if replay is None:
                watch, note = sim.watch_range(sp, world, watch)
                if note is not None:
                    sim_log.log(*note)
            for i, s in zip(scn.robot_ids, sensing, strict=True):
                wire.send(SIM, pr.k_sensing(sid, i), pr.sensing_msg(s), k)
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            filters = [
                robot.propagate(rp, f, s.v, s.omega, s.dt)
                for f, s in zip(filters, sensing, strict=True)
            ]
            for i, f in locals_.items():
                s = sensing[i]
                locals_[i] = strategy.step_local(f, s.v, s.omega, s.dt, s.rel)
            spent += time.perf_counter_ns() - t0
            cpu += time.thread_time_ns() - c0
            for i in scn.robot_ids:
                wire.send(R[i], pr.k_report(sid, i), pr.report_msg(filters[i], sensing[i]), k)
                if i in locals_:
                    wire.send(R[i], pr.k_relpose(sid, i), pr.relpose_msg(locals_[i]), k)
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            fs, out_f = fusion.step(fp, fs, filters, sensing)
            filters = [robot.reset(f, out_f.x, out_f.P, i) for i, f in enumerate(filters)]
            turns = ring.run(fp.ring, out_f)
            cmds = {}
            for i in scn.robot_ids:
                s_i = ring.final_proposal(turns, out_f.order, i)
                belief = Belief(i, k, filters[i].pose, out_f, s_i, locals_.get(i))
                cmds[i] = strategy.next_position(belief)
            spent += time.perf_counter_ns() - t0
            cpu += time.thread_time_ns() - c0
            wire.send(FUS, *pr.to_robots(scn, sid, out_f), k)
            wire.send(FUS, pr.k_posterior(sid), pr.posterior_msg(out_f), k)
            for t in turns:
                key = pr.k_turn(sid, out_f.order, t)
                wire.send(R[t.robot], key, pr.proposal_msg(t), k)
            if turns:
                sweeps.append(turns[-1].sweep + 1)
            for i in scn.robot_ids:
                wire.send(R[i], pr.k_command(sid, i), pr.command_msg(cmds[i]), k)
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            if replay is None:
                world = sim.apply(sp, world, cmds, rng)
            else:
                world = sim.recorded_world(replay, k + 1)
            spent += time.perf_counter_ns() - t0
            cpu += time.thread_time_ns() - c0
            latency.append(spent)
            cpu_ns.append(cpu)
        wire.send(SIM, pr.k_truth(sid), pr.truth_msg(world), scn.steps)
        for name, codec in list(wire.codecs.items()):
            stats = codec.stats(
                latency_ns=latency if name == SIM else (), sweeps=sweeps if name == FUS else ()
            )
            role, ident = name.split("/")
            wire.send(name, pr.k_stats(sid, role, ident), stats, scn.steps)
        return {"latency_ns": latency, "sweeps": sweeps, "cpu_ns": cpu_ns}
    finally:
        if log is not None:
            log.finish()
