"""Plays a recorded UTIAS MR.CLAM dataset as if it were the robots' hardware.

Stands in for :mod:`agents.sim` (the same messages on the same keys): per step k it publishes
each robot's odometry pieces over (t_{k-1}, t_k], its robot-to-robot and landmark
measurements stamped in that interval, and the Vicon ground truth (for the log), then waits
for every robot's command, which recorded data cannot obey (the lockstep still holds). The
commanded velocities are played calibrated by the scenario's ``odometry_calibration`` (fitted
by the launcher on the dataset's training part,
:func:`activesense.datasets.mrclam_noise.fit_calibration`), as a calibrated odometry driver
would deliver them: the robots' filters propagate what `activesense experiment mrclam`'s do.

    python -m activesense.agents.mrclam --scenario S.json --session ID --dataset DIR --connect ...
"""

from __future__ import annotations

import time

from activesense.agents.sim import open_player, player_commands
from activesense.datasets.mrclam_noise import OdometryCalibration, calibrated
from activesense.roles import sim
from activesense.runtime import protocol as pr
from activesense.runtime.process import Context, ProcessConfig, run_main


def main(config: ProcessConfig) -> None:
    with Context("sim", config) as ctx:
        scn, sid = ctx.scn, config.session
        run = sim.recording_of(scn)
        if scn.odometry_calibration:
            run = calibrated(run, OdometryCalibration.from_rows(scn.odometry_calibration))
        if len(run.times) <= scn.steps:
            raise ValueError(f"the dataset covers {len(run.times) - 1} steps, not {scn.steps}")
        mail, alive, robots = open_player(ctx)
        latency = []
        for k in range(scn.steps):
            t0 = time.perf_counter_ns()
            ctx.send(pr.k_truth(sid), pr.truth_msg(sim.recorded_world(run, k)), k)
            for i, s in zip(
                scn.robot_ids, sim.recorded_sensing(run, k, scn.robots.count), strict=True
            ):
                ctx.send(pr.k_sensing(sid, i), pr.sensing_msg(s), k)
            player_commands(ctx, mail, alive, k, robots)
            latency.append(time.perf_counter_ns() - t0)
            mail.advance(k + 1)
        ctx.send(pr.k_truth(sid), pr.truth_msg(sim.recorded_world(run, scn.steps)), scn.steps)
        stats = ctx.codec.stats(latency_ns=latency, timeouts=ctx.timeouts)
        ctx.send(pr.k_stats(sid, "sim", 0), stats, scn.steps)


if __name__ == "__main__":
    run_main(main, "ActiveSense MR.CLAM player (recorded robots' hardware)")
