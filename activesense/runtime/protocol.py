"""The lockstep step protocol: who sends what on which key, and the waits of a step.

Converters between the roles' objects (:mod:`activesense.roles`) and the wire messages
(:mod:`activesense.runtime.messages`) live here, so that a distributed run and the
in-process run (:mod:`activesense.runtime.inprocess`) write the very same messages on the very
same keys. :class:`Mailbox` is a process's single inbox: it decodes and validates every sample,
keeps messages of later steps for later, rejects stale ones, and waits with a deadline (it
lives in :mod:`activesense.runtime.mailbox`, re-exported here).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from activesense.roles import fusion as _fusion
from activesense.roles import ring as _ring
from activesense.roles import robot as _robot
from activesense.roles import sim as _sim
from activesense.roles import strategies as _strategies
from activesense.runtime import keys
from activesense.runtime import messages as m
from activesense.runtime.mailbox import Mailbox, Outbox, Timeout

if TYPE_CHECKING:
    from activesense.runtime.scenario import Scenario

__all__ = ["POLL", "Mailbox", "Outbox", "Timeout"]

#: how often a process's wait looks at the liveliness of those it waits on (and where the
#: session is), s
POLL = 0.05

log = logging.getLogger("activesense.runtime.protocol")

SIM = ("sim", "0")
FUSION = ("fusion", "0")
RECORDER = ("recorder", "0")


@functools.cache
def sender(role: str, ident: int | str) -> str:
    """A process's name, e.g. ``robot/3``; kept, as every wait and liveliness poll of a step
    asks for the same ones again (a cached call is no Python frame)."""
    return f"{role}/{ident}"


# --------------------------------------------------------------------------------------------
# Keys of each stream
# --------------------------------------------------------------------------------------------


def k_sensing(sid: str, i: int | str) -> str:
    return keys.data(sid, "hw", i, "sensing")


def k_truth(sid: str) -> str:
    return keys.data(sid, "sim", 0, "truth")


def k_report(sid: str, i: int | str) -> str:
    return keys.data(sid, "robot", i, "report")


def k_proposal(sid: str, i: int | str) -> str:
    return keys.data(sid, "robot", i, "proposal")


def k_turn(sid: str, order: Iterable[int], t: _ring.Turn) -> str:
    """The key of a ring turn: addressed to the next robot of ``order`` (``robot/<i>/turn-<j>``)
    while the ring goes on, so that a turn wakes only the robot whose turn is next; the final
    turn goes on ``robot/<i>/proposal``, which every ring member and the fusion center hear."""
    if t.done:
        return k_proposal(sid, t.robot)
    ring = [int(j) for j in order]
    return k_turn_to(sid, t.robot, ring[(t.turn + 1) % len(ring)])


def k_turn_to(sid: str, i: int, j: int) -> str:
    """The key of robot i's ring turns addressed to robot j (its successor in the order)."""
    return keys.data(sid, "robot", i, f"turn-{int(j)}")


def k_turns_to(sid: str, j: int) -> str:
    """Every ring turn addressed to robot j, whoever sent it (the ring's order may change)."""
    return keys.streams(sid, "robot", f"turn-{int(j)}")


def k_finals(sid: str) -> str:
    """Every robot's final ring turn."""
    return keys.streams(sid, "robot", "proposal")


def k_command(sid: str, i: int | str) -> str:
    return keys.data(sid, "robot", i, "command")


def k_relpose(sid: str, i: int | str) -> str:
    return keys.data(sid, "robot", i, "relpose")


def relpose_msg(f: _strategies.FollowerFilter) -> m.RelativePose:
    return m.RelativePose(x=f.x, P=f.P)


def k_posterior(sid: str) -> str:
    return keys.data(sid, "fusion", 0, "posterior")


def k_poses(sid: str) -> str:
    """Every robot's own pose posterior (:class:`~activesense.runtime.messages.RobotPoses`):
    what the robots take from the fusion center besides the belief."""
    return keys.data(sid, "fusion", 0, "poses")


def k_target(sid: str) -> str:
    return keys.data(sid, "fusion", 0, "target")


def k_stats(sid: str, role: str, ident: int | str) -> str:
    return keys.data(sid, role, ident, "stats")


# --------------------------------------------------------------------------------------------
# Converters
# --------------------------------------------------------------------------------------------


def sensing_msg(s: _sim.Sensing) -> m.HwSensing:
    return m.HwSensing(
        v=s.v, omega=s.omega, dt=s.dt, rel=s.rel, target=s.target, landmarks=s.landmarks
    )


def truth_msg(world: _sim.World) -> m.Truth:
    """Ground truth; robots without one at this step (NaN rows, recorded data) are left out."""
    ok = np.all(np.isfinite(world.poses), axis=1)
    return m.Truth(
        ids=np.flatnonzero(ok).astype(np.int64), poses=world.poses[ok], target=world.target
    )


def report_msg(f: _robot.OwnFilter, s: _fusion.RobotSensing) -> m.RobotReport:
    """A robot's report to the fusion center: its propagated filter and the measurements it
    forwards (of a :class:`~activesense.roles.sim.Sensing`, or of the hardware's
    ``HwSensing`` as decoded)."""
    return m.RobotReport(
        pose=f.pose, cov=f.cov, phi=f.phi, rel=s.rel, target=s.target, landmarks=s.landmarks
    )


def posterior_msg(out: _fusion.FusionOutput) -> m.Posterior:
    return m.Posterior(
        ids=np.arange(len(out.x), dtype=np.int64),
        x=out.x,
        P=out.P,
        accepted=out.accepted,
        rejected=out.rejected,
    )


def _pose_blocks(out: _fusion.FusionOutput) -> tuple[np.ndarray, np.ndarray]:
    """The robots' ids (state order) and each one's 3x3 block of the joint posterior."""
    n = len(out.x)
    idx = np.arange(n)
    return idx.astype(np.int64), out.P.reshape(n, 3, n, 3)[idx, :, idx, :]  # block (i, i)


def poses_msg(out: _fusion.FusionOutput) -> m.RobotPoses:
    """Each robot's mean and its 3x3 block of the joint posterior ``out.P`` (a session without
    a target; with one, :func:`belief_msg` carries them)."""
    ids, blocks = _pose_blocks(out)
    return m.RobotPoses(ids=ids, x=out.x, P=blocks)


def own_pose(msg: m.RobotPoses | m.TargetBelief, i: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Robot ``i``'s pose and marginal covariance in ``msg`` (None: it has none of robot i)."""
    ids = msg.ids.tolist()
    if i < len(ids) and ids[i] == i:  # state order, as the fusion center sends them
        j = i
    elif i in ids:
        j = ids.index(i)
    else:
        return None
    return msg.x[j], msg.P[j]


def belief_msg(scn: Scenario, out: _fusion.FusionOutput) -> m.TargetBelief:
    """The target belief, the ring's set-up and every robot's pose posterior (as
    :func:`poses_msg`'s)."""
    ids, blocks = _pose_blocks(out)
    return m.TargetBelief(
        x_post=out.x_post,
        P_post=out.P_post,
        x_pred=out.x_pred,
        P_pred=out.P_pred,
        order=out.order,
        cs=out.cs,
        objective0=out.objective0,
        max_sweeps=scn.ring.max_sweeps,
        rtol=scn.ring.rtol,
        ids=ids,
        x=out.x,
        P=blocks,
    )


def k_to_robots(scn: Scenario, sid: str) -> str:
    """The key of what the fusion center sends the robots at a step (:func:`to_robots`)."""
    return k_target(sid) if scn.target.enabled else k_poses(sid)


def to_robots(scn: Scenario, sid: str, out: _fusion.FusionOutput) -> tuple[str, m.WireMessage]:
    """The key and the message of what the fusion center sends the robots at a step: with a
    target, the belief (the ring's set-up and every robot's pose posterior in one message);
    without one, the poses."""
    msg = belief_msg(scn, out) if scn.target.enabled else poses_msg(out)
    return k_to_robots(scn, sid), msg


def poses_type(scn: Scenario) -> type[m.TargetBelief] | type[m.RobotPoses]:
    """The message that carries a robot's pose posterior to it in a session of ``scn``
    (:func:`to_robots`)."""
    return m.TargetBelief if scn.target.enabled else m.RobotPoses


@functools.cache
def _no_posterior() -> m.Posterior:
    """The posterior of no robot (the ring needs the belief only), built once."""
    e2 = np.zeros((0, 0))
    e2.flags.writeable = False
    ids, x = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    ids.flags.writeable = x.flags.writeable = False
    return m.Posterior(ids=ids, x=x, P=e2, accepted=0, rejected=0)


def output_of(post: m.Posterior | None, bel: m.TargetBelief | None) -> _fusion.FusionOutput:
    """The fusion output a robot needs, rebuilt from the two messages (either may be None:
    the ring needs the belief only)."""
    if post is None:
        post = _no_posterior()
    if bel is None:
        e1, e2 = np.zeros(0), np.zeros((0, 0))
        return _fusion.FusionOutput(
            post.x,
            post.P,
            post.accepted,
            post.rejected,
            e1,
            e2,
            e1,
            e2,
            np.zeros(0, dtype=np.int64),
            np.zeros((0, 2)),
            0.0,
        )
    return _fusion.FusionOutput(
        post.x,
        post.P,
        post.accepted,
        post.rejected,
        bel.x_post,
        bel.P_post,
        bel.x_pred,
        bel.P_pred,
        bel.order,
        bel.cs,
        bel.objective0,
    )


def proposal_msg(t: _ring.Turn) -> m.Proposal:
    return m.Proposal(
        sweep=t.sweep,
        turn=t.turn,
        s=t.s,
        ss=t.ss,
        objective=t.objective,
        prev_objective=t.prev_objective,
        done=t.done,
    )


def command_msg(pos: ArrayLike) -> m.Command:
    return m.Command(position=np.asarray(pos, dtype=float))
