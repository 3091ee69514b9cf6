"""One robot: propagates its own pose from odometry, reports to the fusion center, takes its
turn in the Gauss-Seidel ring (or plans by its role) and commands its next position.

Roles: ``tracker`` (one-step, Algorithm 2 ring), ``multistep`` (Chapter 4 plan, first step),
``cl`` (drives its circle; localization only), ``formation`` (follower).

    python -m agents.robot --scenario S.json --session ID --id I --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import numpy as np

from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime import session as ss
from activesense.runtime.process import Context, ProcessConfig, run_main


def _ring(ctx: Context, mail: pr.Mailbox, k: int, i: int, out: ss.FusionOutput) -> np.ndarray:
    """This robot's part of the ring at step k; returns its final proposal s_i."""
    order = [int(j) for j in out.order]
    mm = len(order)
    me = order.index(i)
    pred = pr.sender("robot", order[me - 1])
    last = pr.sender("robot", order[-1])
    sid = ctx.cfg.session
    if mm == 1:
        for turn in ss.ring_run(ctx.scn, out):
            ctx.send(pr.k_proposal(sid, i), pr.proposal_msg(turn), k)
        return turn.s
    if me == 0:
        turn = ss.ring_step(ctx.scn, out, None)
        ctx.send(pr.k_proposal(sid, i), pr.proposal_msg(turn), k)
        if turn.done:
            return turn.s
    while True:
        env = mail.next(m.Proposal, k, {pred, last}, ctx.deadline(k))
        p = env.msg
        if p.done:
            return p.ss[me]
        if env.sender == pred and p.turn == (me - 1) % mm:
            turn = ss.ring_step(ctx.scn, out, pr.turn_of(order[me - 1], p))
            ctx.send(pr.k_proposal(sid, i), pr.proposal_msg(turn), k)
            if turn.done:
                return turn.s


def main(config: ProcessConfig) -> None:
    with Context("robot", config) as ctx:
        scn, sid, i = ctx.scn, config.session, int(config.ident)
        if i not in scn.robot_ids:
            raise ValueError(f"robot id {i} not in the scenario's robots {scn.robot_ids}")
        mail = pr.Mailbox(ctx.codec)
        mail.attach(ctx.bus, pr.k_odometry(sid, i))
        mail.attach(ctx.bus, pr.k_measurements(sid, i))
        mail.attach(ctx.bus, pr.k_posterior(sid))
        if scn.target.enabled:
            mail.attach(ctx.bus, pr.k_target(sid))
        order = ss.ring_members(scn)
        if i in order and len(order) > 1:
            me = order.index(i)
            for j in {order[me - 1], order[-1]} - {i}:
                mail.attach(ctx.bus, pr.k_proposal(sid, j))
        ss.warm_up(scn, "robot")
        ctx.announce()
        sim, fusion = pr.sender(*pr.SIM), pr.sender(*pr.FUSION)
        filt = ss.robot_init(scn, i)
        follower = ss.follower_init(scn, i) if scn.robots.role == "formation" and i else None
        for k in range(scn.steps):
            try:
                odo = mail.wait_one(m.Odometry, k, sim, ctx.deadline(k)).msg
                me_ = mail.wait_one(m.Measurements, k, sim, ctx.deadline(k)).msg
                filt = ss.robot_propagate(scn, filt, odo.v, odo.omega, odo.dt)
                ctx.send(pr.k_state(sid, i), pr.state_msg(filt), k)
                ctx.send(pr.k_robot_meas(sid, i), pr.robot_meas_msg(pr.sensing_of(odo, me_)), k)
                if follower is not None:
                    follower = ss.follower_step(scn, follower, odo.v, odo.omega, odo.dt, me_.rel)
                    ctx.send(pr.k_relpose(sid, i), pr.relpose_msg(follower), k)
                bel = ring_s = None
                if scn.target.enabled:
                    # The belief comes first and carries all the ring needs: the ring runs
                    # while the joint posterior is still on its way.
                    bel = mail.wait_one(m.TargetBelief, k, fusion, ctx.deadline(k)).msg
                    if scn.robots.role == "tracker" and bel.order.size:
                        ring_s = _ring(ctx, mail, k, i, pr.output_of(None, bel))
                post = mail.wait_one(m.Posterior, k, fusion, ctx.deadline(k)).msg
                filt = ss.robot_reset(filt, post.x, post.P, i)
                out = pr.output_of(post, bel)
                if ring_s is not None:
                    cmd = ss.command_of(out.x_pred, ring_s)
                else:
                    cmd = command(ctx, k, i, filt, out, follower)
            except pr.Timeout as exc:
                ctx.timeouts += 1
                ctx.log.error("step %d: %s; holding position", k, exc)
                cmd = filt.pose[:2]
            ctx.send(pr.k_command(sid, i), pr.command_msg(cmd), k)
            mail.advance(k + 1)
        stats = ctx.codec.stats(timeouts=ctx.timeouts)
        ctx.send(pr.k_stats(sid, "robot", i), stats, scn.steps)


def command(ctx: Context, k: int, i: int, filt: ss.OwnFilter, out, follower=None):
    """The next position by the robot's role (trackers: from the ring, above)."""
    scn = ctx.scn
    role = scn.robots.role
    if role == "multistep":
        return ss.multistep_command(scn, i, filt.pose, out.x_post, out.P_post)
    if role == "cl":
        return ss.cl_path_command(scn, i, k)
    if role == "formation":
        return ss.formation_command(scn, i, k, follower, out.x)
    return filt.pose[:2]


if __name__ == "__main__":
    run_main(main, "ActiveSense robot process")
