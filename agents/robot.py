"""One robot: propagates its own pose from odometry, reports to the fusion center, takes its
turn in the Gauss-Seidel ring (or plans by its role) and commands its next position.

Behaviours (:mod:`activesense.roles.strategies`, by ``robots.role``): ``tracker`` (one-step,
Algorithm 2 ring), ``multistep`` (Chapter 4 plan, first step), ``cl`` (drives its circle;
localization only), ``formation`` (leader or follower), ``replay`` (holds).

Faults: every wait has the step's deadline and is cut short when a process it waits on leaves
(Zenoh liveliness): the robot then holds its position for the step. A robot that fell behind
(its link was down) jumps to the newest step it hears of; a restarted robot (the launcher sets
``ACTIVESENSE_RESTARTS``) starts from the fusion center's latest pose posterior of it; when the
fusion center comes back (a new instance), the robot sends it the current step's report again.

    python -m activesense.agents.robot --scenario S.json --session ID --id I \
        --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import time
from collections.abc import Set
from typing import NamedTuple

import numpy as np

from activesense.roles import ring, robot
from activesense.roles.fusion import FusionOutput
from activesense.roles.params import RingParams, RobotParams
from activesense.roles.ring import Turn
from activesense.roles.robot import OwnFilter
from activesense.roles.strategies import Belief, strategy_for
from activesense.roles.warmup import warm_up
from activesense.runtime import bus as busmod
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime.mailbox import restarts
from activesense.runtime.process import Context, ProcessConfig, run_main
from activesense.runtime.protocol import POLL


class Left(pr.Timeout):
    """A process this wait depends on left the session."""


class Behind(pr.Timeout):
    """The session went past the step this robot waits on (its link was down)."""


class Robot:
    """The state of one robot process between steps."""

    def __init__(self, ctx: Context, i: int):
        self.ctx, self.scn, self.i, self.sid = ctx, ctx.scn, i, ctx.cfg.session
        self.ring_params = RingParams.from_scenario(ctx.scn)
        self.mail = pr.Mailbox(ctx.codec)
        self.alive = busmod.AliveSet()
        self.sim, self.fusion = pr.sender(*pr.SIM), pr.sender(*pr.FUSION)
        self.fusion_instances: set[str] = set()
        self.report: list[tuple[str, object]] = []  # this step's messages to the fusion center
        self.k = 0
        self._plan: tuple[tuple[int, ...], RingPlan | None] | None = None  # order, its plan

    # -- waits ----------------------------------------------------------------------------

    def _check(self, needed) -> None:
        self.alive.poll()
        gone = set(needed) - self.alive.up()
        if gone:
            raise Left(f"{sorted('/'.join(g) for g in gone)} left the session")
        fus = self.alive.members.get(pr.FUSION, set())
        if fus - self.fusion_instances:  # the fusion center came back: tell it again
            if self.fusion_instances:
                self.ctx.log.warning("step %d: fusion center restarted; report sent again", self.k)
                for key, msg in self.report:
                    self.ctx.send(key, msg, self.k)
            self.fusion_instances = set(fus)

    def one(self, cls, sender: str, needed=(), deadline=None, ahead: int = 0):
        """One message of type ``cls`` of this step from ``sender`` (Timeout at the step's
        deadline; Left when one of ``needed`` (role, id) leaves first; Behind when sensing
        of a step beyond this one + ``ahead`` came: the session went on without this robot,
        e.g. while its link was down)."""
        deadline = self.ctx.deadline(self.k) if deadline is None else deadline
        while True:  # who left and where the session is: looked at only while nothing comes
            now = time.monotonic()
            try:
                return self.mail.wait_one(cls, self.k, sender, min(deadline, now + POLL)).msg
            except pr.Timeout:
                if time.monotonic() >= deadline:
                    raise
            self._check(needed)
            self.behind(ahead)

    def behind(self, ahead: int = 0) -> None:
        """Raise Behind if sensing of a step beyond this one + ``ahead`` is waiting (before
        its command, a robot can see the next step's sensing only if the sim went on
        without it; after its command, the next step's comes as a matter of course)."""
        newest = self.mail.newest_step(m.HwSensing)
        if newest is not None and newest > self.k + ahead:
            raise Behind(f"the session is at step {newest}, this robot at {self.k}")

    def next_turn(self, senders: Set[str], needed, deadline: float) -> m.Envelope:
        while True:
            try:
                return self.mail.next(
                    m.Proposal, self.k, senders, min(deadline, time.monotonic() + POLL)
                )
            except pr.Timeout:
                if time.monotonic() >= deadline:
                    raise
            self._check(needed)
            self.behind()

    def reset(self, filt: OwnFilter, poses: m.RobotPoses | m.TargetBelief) -> OwnFilter:
        """The own filter from the fusion center's posterior of this robot (unchanged, and
        logged, when ``poses`` has none of it)."""
        fast = robot.reset_from_poses(poses.ids, poses.x, poses.P, self.i)
        if fast is not None:
            return fast
        own = pr.own_pose(poses, self.i)
        if own is None:
            self.ctx.log.error("step %d: the fusion center sent no pose of this robot", self.k)
            return filt
        return robot.reset_own(filt, *own)

    # -- the ring ---------------------------------------------------------------------------

    def ring(self, out: FusionOutput) -> np.ndarray | None:
        """This robot's part of the ring at this step; its final proposal s_i (None: it is not
        in the ring this step)."""
        plan = self._ring_plan(tuple(out.order.tolist()))
        if plan is None:
            return None
        if plan.size == 1:
            for turn in ring.run(self.ring_params, out):
                self._send_turn(plan, turn)
            return turn.s
        rg = ring.Ring(self.ring_params, out)  # what every turn of this step reads, once
        if plan.me == 0:
            turn = rg.step(None)
            self._send_turn(plan, turn)
            if turn.done:
                return turn.s
        deadline = self.ctx.deadline(self.k)
        while True:
            env = self.next_turn(plan.members, plan.needed, deadline)
            p = env.msg
            if p.done:
                return p.ss[plan.me]
            if env.sender == plan.pred and p.turn == (plan.me - 1) % plan.size:
                turn = rg.step(p)  # the Proposal as it came
                self._send_turn(plan, turn)
                if turn.done:
                    return turn.s

    def _send_turn(self, plan: RingPlan, turn: Turn) -> None:
        """To the successor while the ring goes on; the final turn to all (pr.k_turn)."""
        key = plan.final_key if turn.done else plan.turn_key
        self.ctx.send(key, pr.proposal_msg(turn), self.k)

    def _ring_plan(self, order: tuple[int, ...]) -> RingPlan | None:
        """This robot's place in a ring ``order`` (None: not in it). The order is mostly the
        same step after step: the plan of the last one is kept."""
        if self._plan is not None and self._plan[0] == order:
            return self._plan[1]
        plan = None
        i = self.i
        if i in order:
            mm, me = len(order), order.index(i)
            plan = RingPlan(
                me=me,
                size=mm,
                pred=pr.sender("robot", order[me - 1]),
                members=frozenset(pr.sender("robot", j) for j in order if j != i),
                needed=frozenset(("robot", str(j)) for j in order if j != i),
                turn_key=pr.k_turn_to(self.sid, i, order[(me + 1) % mm]),
                final_key=pr.k_proposal(self.sid, i),
            )
        self._plan = (order, plan)
        return plan


class RingPlan(NamedTuple):
    """A robot's place in the ring's order, with what its turns need (:meth:`Robot.ring`)."""

    me: int  #: its index in the order
    size: int  #: robots in the ring
    pred: str  #: and name
    members: frozenset[str]  #: the others' names
    needed: frozenset[tuple[str, str]]  #: the others as (role, id), for liveliness
    turn_key: str  #: its turns, addressed to its successor
    final_key: str  #: its final turn, to all


def main(config: ProcessConfig) -> None:
    with Context("robot", config) as ctx:
        scn, sid, i = ctx.scn, config.session, int(config.ident)
        if i not in scn.robot_ids:
            raise ValueError(f"robot id {i} not in the scenario's robots {scn.robot_ids}")
        rb = Robot(ctx, i)
        mail = rb.mail
        mail.attach(ctx.bus, pr.k_sensing(sid, i))
        # its own block (in the belief when there is a target): not the joint posterior
        mail.attach(ctx.bus, pr.k_to_robots(scn, sid))
        poses_type = pr.poses_type(scn)
        members = RingParams.from_scenario(scn).members
        if members:
            mail.attach(ctx.bus, pr.k_turns_to(sid, i))
            for j in set(members) - {i}:  # the others' final turns
                mail.attach(ctx.bus, pr.k_proposal(sid, j))
        rb.alive.attach(ctx.bus, sid)
        own = [pr.k_report(sid, i), pr.k_command(sid, i)]
        if i in members:  # its final turn, and its turns to each possible successor
            own += [pr.k_proposal(sid, i)] + [pr.k_turn_to(sid, i, j) for j in members if j != i]
        ctx.bus.declare(own)
        warm_up(scn, "robot")
        rp, strategy = RobotParams.from_scenario(scn), strategy_for(scn)
        filt = robot.init(rp, i)
        if restarts() > 0:
            filt = rejoin(rb, filt)
        ctx.announce()
        team = [pr.FUSION] + [("robot", j) for j in members if j != i]
        if rb.alive.wait_for(team if rb.k == 0 else [pr.FUSION], scn.startup_timeout):
            ctx.log.warning("not every process of the session is up at the start")
        local = strategy.init_local(i)  # the behaviour's own filter (a formation follower)
        k_report, k_command = own[:2]  # this robot's keys, made once
        while rb.k < scn.steps:
            k = rb.k
            try:
                sensed = rb.one(m.HwSensing, rb.sim, deadline=ctx.deadline(k))
            except pr.Timeout as exc:
                if catch_up(rb, exc):
                    continue
                break
            filt = robot.propagate(rp, filt, sensed.v, sensed.omega, sensed.dt)
            rb.report = [(k_report, pr.report_msg(filt, sensed))]
            if local is not None:
                local = strategy.step_local(local, sensed.v, sensed.omega, sensed.dt, sensed.rel)
                rb.report.append((pr.k_relpose(sid, i), pr.relpose_msg(local)))
            for key, msg in rb.report:
                ctx.send(key, msg, k)
            post: m.RobotPoses | m.TargetBelief | None = None  # what has this robot's posterior
            try:
                bel = ring_s = out_bel = None
                if scn.target.enabled:
                    # One message carries all the ring needs and the pose posteriors.
                    bel = post = rb.one(m.TargetBelief, rb.fusion)
                    out_bel = pr.output_of(None, bel)
                    if strategy.uses_ring and bel.order.size:
                        ring_s = rb.ring(out_bel)
                if ring_s is not None and out_bel is not None:
                    # the command needs the belief only: the own filter is reset after it goes
                    belief = Belief(i, k, filt.pose, out_bel, ring_s, local)
                else:  # from the fused estimate (a tracker out of the ring: hold)
                    if post is None:  # (no target: the poses come alone)
                        post = rb.one(poses_type, rb.fusion)
                    fused = rb.reset(filt, post)
                    belief = Belief(i, k, fused.pose, pr.output_of(None, bel), None, local)
                cmd = strategy.next_position(belief)
            except pr.Timeout as exc:
                ctx.timeouts += 1
                ctx.log.error("step %d: %s; holding position", k, exc)
                cmd = filt.pose[:2]
            ctx.send(k_command, pr.command_msg(cmd), k)
            if post is None:
                try:
                    post = rb.one(poses_type, rb.fusion, ahead=1)
                except pr.Timeout as exc:  # no posterior: Phi keeps accumulating
                    ctx.log.error("step %d: %s; own filter not reset", k, exc)
            if post is not None:
                filt = rb.reset(filt, post)
            rb.k = k + 1
            mail.advance(rb.k)
        stats = ctx.codec.stats(timeouts=ctx.timeouts)
        ctx.send(pr.k_stats(sid, "robot", i), stats, scn.steps)


def catch_up(rb: Robot, exc: Exception) -> bool:
    """After a wait for the sensing ran out: jump to the newest step heard of (True), wait on
    while the sim is up (True), or end (False: the sim is gone, the session is over)."""
    newest = rb.mail.newest_step(m.HwSensing)
    ahead = rb.mail.ahead
    if newest is None and ahead is not None and ahead > rb.k:  # so far ahead it kept none
        newest = ahead + 1
    if newest is not None and newest > rb.k:
        rb.ctx.log.warning("step %d: behind the session, jumping to step %d", rb.k, newest)
        rb.k = newest
        rb.mail.advance(newest)
        return True
    rb.alive.poll()
    if pr.SIM in rb.alive.up():
        rb.ctx.log.warning("step %d: %s; waiting on", rb.k, exc)
        return True
    return False


def rejoin(rb: Robot, filt: OwnFilter) -> OwnFilter:
    """A restarted robot: its filter from the fusion center's next pose posterior of it; it
    takes part from the step after."""
    deadline = time.monotonic() + rb.scn.startup_timeout + rb.scn.step_timeout
    rb.alive.wait_for([pr.SIM], rb.scn.step_timeout)
    while time.monotonic() < deadline:
        rb.alive.poll()
        if pr.SIM not in rb.alive.up():  # the session ended before this robot was back
            rb.ctx.log.warning("restarted after the end of the session: nothing to rejoin")
            rb.k = rb.scn.steps
            return filt
        env = rb.mail.newest(pr.poses_type(rb.scn))
        if env is not None:
            step = env.step
            rb.k = step + 1
            rb.mail.advance(rb.k)
            rb.ctx.log.warning("rejoined from the posterior of step %d", step)
            return rb.reset(filt, env.msg)
        time.sleep(POLL)
    raise RuntimeError("restarted, but no posterior of the fusion center came in time")


if __name__ == "__main__":
    run_main(main, "ActiveSense robot process")
