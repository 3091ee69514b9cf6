"""The fusion center: joint CL update (Modified Householder QR), target EKF, ring set-up.

Per step k it waits for every robot's propagated state and measurements (or the deadline),
calls :func:`activesense.runtime.session.fusion_step`, publishes the joint posterior and the
target belief (posterior at k, prior for k+1, ring order and c_i), then follows the ring to
its end to count the sweeps.

    python -m fusion.center --scenario S.json --session ID --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime import session as ss
from activesense.runtime.process import Context, ProcessConfig, run_main


def main(config: ProcessConfig) -> None:
    with Context("fusion", config) as ctx:
        scn, sid = ctx.scn, config.session
        mail = pr.Mailbox(ctx.codec)
        mail.attach(ctx.bus, pr.keys.streams(sid, "robot", "state"))
        mail.attach(ctx.bus, pr.keys.streams(sid, "robot", "measurements"))
        order = ss.ring_members(scn)
        if order:
            mail.attach(ctx.bus, pr.k_proposal(sid, order[-1]))
        ss.warm_up(scn, "fusion")
        ctx.announce()
        robots = [pr.sender("robot", i) for i in scn.robot_ids]
        fs = ss.fusion_init(scn)
        sweeps = []
        for k in range(scn.steps):
            got_s = mail.wait(m.RobotState, k, set(robots), ctx.deadline(k))
            got_m = mail.wait(m.RobotMeasurements, k, set(robots), ctx.deadline(k))
            missing = sorted(set(robots) - set(got_s) | set(robots) - set(got_m))
            if missing:
                ctx.timeouts += 1
                ctx.log.error("step %d: nothing from %s by the deadline", k, missing)
            states = [pr.filter_of(got_s[r].msg) if r in got_s else None for r in robots]
            meas = [pr.meas_of(got_m[r].msg) if r in got_m else None for r in robots]
            fs, out = ss.fusion_step(scn, fs, states, meas)
            if scn.target.enabled:  # first: the ring starts on it
                ctx.send(pr.k_target(sid), pr.belief_msg(scn, out), k)
            ctx.send(pr.k_posterior(sid), pr.posterior_msg(out), k)
            if order:
                last = pr.sender("robot", order[-1])
                try:
                    while True:
                        p = mail.next(m.Proposal, k, {last}, ctx.deadline(k)).msg
                        if p.done:
                            sweeps.append(p.sweep + 1)
                            break
                except pr.Timeout as exc:
                    ctx.timeouts += 1
                    sweeps.append(0)
                    ctx.log.error("step %d: %s", k, exc)
            mail.advance(k + 1)
        stats = ctx.codec.stats(sweeps=sweeps, timeouts=ctx.timeouts)
        ctx.send(pr.k_stats(sid, "fusion", 0), stats, scn.steps)


if __name__ == "__main__":
    run_main(main, "ActiveSense fusion center")
