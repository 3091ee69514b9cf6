"""The simulator: ground truth of robots and target, noisy odometry and measurements, the
step clock. The one process a hardware driver would replace (it publishes the same messages
on the ``hw/<robot>`` keys: each robot's odometry and measurements of a step in one
``sensing`` message).

Waits until every process of the session is up (liveliness), then runs the lockstep steps:
publish each robot's sensing of step k (odometry and measurements), wait for every robot's
command (or the deadline), move the truth: step k+1. Paced at ``rate_hz`` when the scenario
sets it.

    python -m activesense.agents.sim --scenario S.json --session ID --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import time

import numpy as np

from activesense.roles import sim
from activesense.roles.params import SimParams
from activesense.roles.warmup import warm_up
from activesense.runtime import bus as busmod
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime.process import Context, ProcessConfig, run_main
from activesense.runtime.protocol import POLL


def expected_members(scn) -> list[tuple[str, str]]:
    return [("robot", str(i)) for i in scn.robot_ids] + [pr.FUSION, pr.RECORDER]


#: how long a suspect robot (up, but silent by an earlier deadline) is waited for once the
#: others' commands are in, s
SUSPECT_GRACE = 0.2


def wait_for_team(ctx: Context) -> busmod.AliveSet:
    """Wait until every process of the session is up; returns the liveliness watch."""
    alive = busmod.AliveSet().attach(ctx.bus, ctx.cfg.session)
    missing = alive.wait_for(expected_members(ctx.scn), ctx.scn.startup_timeout)
    if missing:
        raise RuntimeError(f"not up after {ctx.scn.startup_timeout} s: {sorted(missing)}")
    return alive


def up_names(alive: busmod.AliveSet) -> set[str]:
    alive.poll()
    return set(alive.of_up(_names))  # made again only after a change of liveliness


def _names(up: frozenset[tuple[str, str]]) -> frozenset[str]:
    return frozenset(pr.sender(r, i) for r, i in up)


def wait_commands(mail, alive, k: int, robots: dict, deadline: float, suspects=()) -> dict:
    """Every command of step k from the robots that are up (one that leaves is not waited
    for: it holds its position, its hardware stays where it is), and from the ``suspects``
    what they send by then (:meth:`activesense.runtime.mailbox.Mailbox.wait_up`)."""
    return mail.wait_up(
        m.Command, k, lambda: set(robots) & up_names(alive), deadline, suspects, POLL,
        SUSPECT_GRACE,
    )  # fmt: skip


def open_player(ctx: Context):
    """The set-up of a player of recorded hardware data (:mod:`agents.mrclam`,
    :mod:`agents.replay`): its inbox of the robots' commands, announced, once every process
    of the session is up. Returns ``(mail, alive, robots)``, robots by sender name."""
    mail = pr.Mailbox(ctx.codec)
    mail.attach(ctx.bus, pr.keys.streams(ctx.cfg.session, "robot", "command"))
    ctx.announce()
    alive = wait_for_team(ctx)
    return mail, alive, {pr.sender("robot", i): i for i in ctx.scn.robot_ids}


def player_commands(ctx: Context, mail, alive, k: int, robots: dict) -> dict:
    """A player's commands of step k (recorded data cannot obey them: the lockstep holds);
    a robot that sent none is counted as a timeout and logged."""
    got = wait_commands(mail, alive, k, robots, ctx.deadline(k))
    if len(got) < len(robots):
        ctx.timeouts += 1
        ctx.log.error("step %d: no command from %s", k, sorted(set(robots) - set(got)))
    return got


def main(config: ProcessConfig) -> None:
    with Context("sim", config) as ctx:
        scn, sid = ctx.scn, config.session
        mail = pr.Mailbox(ctx.codec)
        mail.attach(ctx.bus, pr.keys.streams(sid, "robot", "command"))
        warm_up(scn, "sim")
        sp = SimParams.from_scenario(scn)
        ctx.bus.declare([pr.k_truth(sid)])
        hw_keys = [pr.k_sensing(sid, i) for i in scn.robot_ids]
        ctx.bus.declare(hw_keys)
        ctx.announce()
        alive = wait_for_team(ctx)
        robots = {pr.sender("robot", i): i for i in scn.robot_ids}
        suspects: set[str] = set()
        rng = np.random.default_rng(scn.seed)
        world = sim.init(sp, rng)
        latency, late = [], 0
        watch = sim.RangeWatch()
        period = 1.0 / scn.rate_hz if scn.rate_hz > 0 else 0.0
        t_start = time.monotonic()
        for k in range(scn.steps):
            if period:
                # Pacing of a real-time session (the clock this process owns), not a sync.
                time.sleep(max(0.0, t_start + k * period - time.monotonic()))
            t0 = time.perf_counter_ns()
            ctx.send(pr.k_truth(sid), pr.truth_msg(world), k)
            watch, note = sim.watch_range(sp, world, watch)
            if note is not None:
                ctx.log.log(*note)
            for key, s in zip(hw_keys, sim.sense(sp, world, rng), strict=True):
                ctx.send(key, pr.sensing_msg(s), k)
            got = wait_commands(mail, alive, k, robots, ctx.deadline(k), suspects)
            silent = (set(robots) - set(got) - suspects) & up_names(alive)
            if silent:
                ctx.timeouts += 1
                ctx.log.error("step %d: no command from %s; not waited for until heard from "
                              "again", k, sorted(silent))  # fmt: skip
            suspects = ((suspects | silent) - set(got)) & up_names(alive)
            world = sim.apply(sp, world, {robots[n]: e.msg.position for n, e in got.items()}, rng)
            dt_ns = time.perf_counter_ns() - t0
            latency.append(dt_ns)
            if period and dt_ns > period * 1e9:
                late += 1
            mail.advance(k + 1)
        ctx.send(pr.k_truth(sid), pr.truth_msg(world), scn.steps)
        stats = ctx.codec.stats(latency_ns=latency, timeouts=ctx.timeouts, late=late)
        ctx.send(pr.k_stats(sid, "sim", 0), stats, scn.steps)


if __name__ == "__main__":
    run_main(main, "ActiveSense simulator (stands in for the robots' hardware)")
