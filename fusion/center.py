"""The fusion center: joint CL update (Modified Householder QR), target EKF, ring set-up.

Per step k it waits for the report (propagated state and measurements) of every robot that is up
(Zenoh liveliness; a robot that leaves is dropped from the wait at once, one that comes back
is waited for from the next step), calls :func:`activesense.roles.fusion.step`,
restricts the ring to the robots it heard from, publishes what the robots take in one message
(the target belief: posterior at k, prior for k+1, ring order and c_i, and every robot's own
pose posterior; the ring starts on it; without a target, the poses alone), writes its
checkpoint, publishes the joint posterior (for the log), then follows the ring to its end to
count the sweeps.

The checkpoint (DIR/checkpoint/fusion.ckpt, two slots written in place, one each step;
:mod:`activesense.runtime.checkpoint`) holds the belief and
the step's outputs. A respawned fusion center (the launcher sets ``ACTIVESENSE_RESTARTS``)
starts from it: it publishes the checkpointed step's outputs again (for robots still waiting
on them) and goes on from the next step; the robots, seeing its new liveliness token, send it
their report of the step again.

    python -m activesense.fusion.center --scenario S.json --session ID --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from activesense.roles import fusion, ring
from activesense.roles.fusion import FusionOutput, FusionState
from activesense.roles.params import FusionParams
from activesense.roles.warmup import warm_up
from activesense.runtime import bus as busmod
from activesense.runtime import checkpoint as ck
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime.mailbox import restarts
from activesense.runtime.process import Context, ProcessConfig, run_main
from activesense.runtime.protocol import POLL

#: how long a suspect (up, but silent by an earlier deadline) is waited for once the others
#: are in, s: it is heard from again as soon as it answers, and costs at most this a step
SUSPECT_GRACE = 0.2
_OUT_FIELDS = ("x", "P", "x_post", "P_post", "x_pred", "P_pred", "order", "cs")


#: the robots' departures and arrivals as the fusion center saw them (session folder)
MEMBERSHIP = "membership.json"


def write_json_atomic(path: Path, obj) -> None:
    import json

    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def checkpoint_path(out_dir) -> Path:
    return Path(out_dir) / "checkpoint" / CHECKPOINT_NAME


#: the checkpoint's file (:mod:`activesense.runtime.checkpoint`: two slots written in place)
CHECKPOINT_NAME = "fusion.ckpt"
#: fsync each checkpoint: survives a power loss, not only the process's death (off: it costs
#: a disk flush every step, and a respawn only has to survive the process's own death)
CHECKPOINT_FSYNC = False


def checkpoint_doc(k: int, fs: FusionState, out: FusionOutput) -> dict:
    """The checkpoint of step k: the belief and the step's outputs."""
    return {
        "step": int(k),
        "accepted": int(out.accepted),
        "rejected": int(out.rejected),
        "objective0": float(out.objective0),
        "fs": {n: ck.pack_array(getattr(fs, n)) for n in ("x", "P", "tx", "tP")},
        "out": {n: ck.pack_array(getattr(out, n)) for n in _OUT_FIELDS},
    }


def read_checkpoint(path: Path, session: str):
    """(step, FusionState, FusionOutput, sweeps) of the session's checkpoint
    (:class:`activesense.runtime.checkpoint.CheckpointError` when it has none)."""
    k, z, sweeps = ck.read(path, session)
    fs = FusionState(*(ck.unpack_array(z["fs"][n]) for n in ("x", "P", "tx", "tP")))
    o = {n: ck.unpack_array(z["out"][n]) for n in _OUT_FIELDS}
    out = FusionOutput(
        o["x"], o["P"], int(z["accepted"]), int(z["rejected"]), o["x_post"], o["P_post"],
        o["x_pred"], o["P_pred"], o["order"], o["cs"], float(z["objective0"]),
    )  # fmt: skip
    return k, fs, out, sweeps


class Fusion:
    def __init__(self, ctx: Context):
        self.ctx, self.scn, self.sid = ctx, ctx.scn, ctx.cfg.session
        self.mail = pr.Mailbox(ctx.codec)
        self.alive = busmod.AliveSet()
        self.robots = {pr.sender("robot", i): i for i in ctx.scn.robot_ids}
        self.names = {i: name for name, i in self.robots.items()}  # made once, not per wait
        self.up_robots: set[int] = set()
        # the liveliness version and the set that present() last made of it
        self._present: tuple[int, set[int] | None] = (-1, None)
        self.events: list[dict] = []  # robots leaving and joining: step, time
        # up, but silent by a deadline: not waited for until heard from again (a robot whose
        # link came back but whose traffic does not, must not cost every step a deadline)
        self.suspects: set[int] = set()
        self.robot_ids = frozenset(self.robots.values())

    def _robots_of(self, up: frozenset[tuple[str, str]]) -> set[int]:
        """The session's robots among the processes ``up``."""
        return {int(i) for (r, i) in up if r == "robot"} & self.robot_ids

    def present(self, k: int) -> set[int]:
        """Robots up now (the caller does not change the set); arrivals and departures are
        logged with the step. Looked at again only after a change of liveliness: the step's
        waits ask about five times a step, and a change is rare."""
        self.alive.poll()
        seen = self._present
        if seen[0] == self.alive.version and seen[1] is self.up_robots:
            return self.up_robots
        up = self._robots_of(self.alive.up())
        for i in sorted(self.up_robots - up):
            self._event("left", i, k)
        for i in sorted(up - self.up_robots):
            self.suspects.discard(i)
            if self.events or k > 0:
                self._event("joined", i, k)
        self.up_robots = up
        self._present = (self.alive.version, up)
        return up

    def _event(self, what: str, i: int, k: int) -> None:
        self.events.append({"robot": i, "event": what, "step": k, "time_ns": time.time_ns()})
        self.ctx.log.warning("step %d: robot %d %s the session", k, i, what)
        write_json_atomic(Path(self.ctx.cfg.out) / MEMBERSHIP, self.events)

    def wait_all(self, cls, k, want: set[int], deadline: float, also=()) -> dict[str, m.Envelope]:
        """A ``cls`` of step k from each robot of ``want`` that stays up, and from the robots
        of ``also`` (suspects) what they send by then (:meth:`Mailbox.wait_up`)."""
        return self.mail.wait_up(
            cls,
            k,
            lambda: {self.names[i] for i in want & self.present(k)},
            deadline,
            {self.names[i] for i in also},
            POLL,
            SUSPECT_GRACE,
        )

    def ring_end(self, k: int, out: FusionOutput, deadline: float) -> int:
        """Sweeps of the ring at k (0: it did not finish: a member left or the deadline)."""
        members = {int(j) for j in out.order}
        last = pr.sender("robot", int(out.order[-1]))
        while True:
            try:  # what came first; who left only when nothing came (robots that end the
                # session leave right after its last ring)
                p = self.mail.next(
                    m.Proposal, k, {last}, min(deadline, time.monotonic() + POLL)
                ).msg
            except pr.Timeout:
                if members - self.present(k):
                    return 0
                newest = self.mail.newest_step(m.RobotReport)
                if newest is not None and newest > k:  # the ring ended while this process was
                    return 0  # down (a respawn): the robots report the next step already
                if time.monotonic() >= deadline:
                    raise
                continue
            if p.done:
                return p.sweep + 1


def main(config: ProcessConfig) -> None:
    with Context("fusion", config) as ctx:
        scn, sid = ctx.scn, config.session
        fu = Fusion(ctx)
        mail = fu.mail
        mail.attach(ctx.bus, pr.keys.streams(sid, "robot", "report"))
        fp = FusionParams.from_scenario(scn)
        if fp.ring.members:
            mail.attach(ctx.bus, pr.k_finals(sid))
        fu.alive.attach(ctx.bus, sid)
        warm_up(scn, "fusion")
        ctx.bus.declare([pr.k_to_robots(scn, sid), pr.k_posterior(sid)])
        ckpt = checkpoint_path(config.out)
        checkpointing = getattr(getattr(scn, "respawn", None), "checkpoint", True)
        fs, sweeps, k = fusion.init(fp), [], 0
        restarted = restarts() > 0
        if restarted and ckpt.exists():
            try:
                k0, fs, out, sweeps = read_checkpoint(ckpt, sid)
            except ck.CheckpointError as exc:
                ctx.log.error("restarted without a checkpoint: %s", exc)
            else:
                k = k0 + 1
                mail.advance(k)
                ctx.log.warning("restarted from the checkpoint of step %d", k0)
        saver = ck.Checkpoint(ckpt, sid, CHECKPOINT_FSYNC) if checkpointing else None
        ctx.announce()
        if restarted and k > 0:  # for robots still waiting on the checkpointed step
            ctx.send(*pr.to_robots(scn, sid, out), k - 1)
            ctx.send(pr.k_posterior(sid), pr.posterior_msg(out), k - 1)
        missing = fu.alive.wait_for([("robot", i) for i in scn.robot_ids], scn.startup_timeout)
        if missing and not restarted:
            ctx.log.warning("robots %s not up at the start", sorted(i for _, i in missing))
        fu.up_robots = set(fu.robots.values())
        while k < scn.steps:
            deadline = ctx.deadline(k)
            up = fu.present(k)
            want, suspects = up - fu.suspects, up & fu.suspects
            got = fu.wait_all(m.RobotReport, k, want, deadline, suspects)
            if not got:
                newest = mail.newest_step(m.RobotReport)
                if newest is not None and newest > k:
                    ctx.log.warning("step %d: nothing heard; the robots are at step %d", k, newest)
                    k = newest
                    mail.advance(k)
                    continue
            heard = {fu.robots[r] for r in got}
            silent = want - heard
            if silent:
                ctx.timeouts += 1
                ctx.log.error("step %d: nothing from robots %s by the deadline; not waited "
                              "for until heard from again", k, sorted(silent))  # fmt: skip
            fu.suspects = (fu.suspects | silent) - heard
            # the decoded reports as they are: fusion.step reads their fields (OwnBlock and
            # RobotSensing, both the same report), no object made per robot and step
            reports = [got[r].msg if r in got else None for r in fu.robots]
            fs, out = fusion.step(fp, fs, reports, reports)
            out = ring.setup(fp.ring, out, heard)
            ctx.send(*pr.to_robots(scn, sid, out), k)  # first: the ring starts on it
            if saver is not None:
                saver.write(k, checkpoint_doc(k, fs, out))
            ctx.send(pr.k_posterior(sid), pr.posterior_msg(out), k)  # the joint one, the log's
            if out.order.size:
                try:
                    sweeps.append(fu.ring_end(k, out, deadline))
                except pr.Timeout as exc:
                    ctx.timeouts += 1
                    sweeps.append(0)
                    ctx.log.error("step %d: %s", k, exc)
                if saver is not None:
                    saver.add_sweeps(k, sweeps[-1])
            k += 1
            mail.advance(k)
        stats = ctx.codec.stats(sweeps=sweeps, timeouts=ctx.timeouts)
        ctx.send(pr.k_stats(sid, "fusion", 0), stats, scn.steps)


if __name__ == "__main__":
    run_main(main, "ActiveSense fusion center")
