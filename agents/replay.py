"""Plays a recorded session.mcap as if it were the robots' hardware.

Sibling of :mod:`agents.mrclam` (the same messages on the same keys as :mod:`agents.sim`): per
step k it republishes, under this session's id, the recorded ground truth (for the log) and
each robot's recorded sensing of step k (odometry and measurements), then waits for every
robot's command (lockstep). The recorded sensing was produced in closed loop with the recorded
commands, which the recording cannot obey again; with deterministic robots and fusion the new
commands are the recorded ones, and so are the estimates (``activesense replay`` compares).

Pace: ``fast`` (the next step as soon as every command is in) or ``recorded`` (step k starts at
the recorded step time, relative to the first step, or later when the team is slower).

After every step it rewrites DIR/replay.progress with the number of steps done (DIR: ``--out``),
which ``activesense replay`` shows as its progress bar.

    python -m activesense.agents.replay --scenario S.json --session ID --recording R.mcap \
        --pace fast ...
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from activesense.agents.sim import open_player, player_commands
from activesense.runtime import keys
from activesense.runtime import protocol as pr
from activesense.runtime import sessionfile as sf
from activesense.runtime.process import Context, ProcessConfig, run_main

PROGRESS_NAME = "replay.progress"


def _progress(path: Path, done: int) -> None:
    """Steps done so far, written atomically (a reader never sees a partial number)."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(f"{done}\n")
    os.replace(tmp, path)


def _order(item) -> tuple:
    """The sim's order within a step: truth, then each robot's sensing."""
    role, ident, name = item[0].split("/")
    return (role != "sim", int(ident), sf.HW_STREAMS.index(name) if role == "hw" else 0)


def main(config: ProcessConfig) -> None:
    if not config.recording:
        raise ValueError("the replay player needs --recording SESSION.mcap")
    with Context("sim", config) as ctx:
        scn, sid = ctx.scn, config.session
        rec = sf.read(config.recording, hardware=True)
        if rec.hw_steps < scn.steps:
            raise ValueError(
                f"{config.recording} has hardware messages of {rec.hw_steps} steps, not {scn.steps}"
            )
        progress = Path(config.out) / PROGRESS_NAME
        mail, alive, robots = open_player(ctx)
        latency = []
        t_start = time.monotonic()
        stamp0 = rec.stamps.get(0, 0)
        for k in range(scn.steps):
            if config.pace == "recorded" and k in rec.stamps:
                # the recorded clock, not a synchronisation: the lockstep waits below are that
                time.sleep(max(0.0, t_start + (rec.stamps[k] - stamp0) * 1e-9 - time.monotonic()))
            t0 = time.perf_counter_ns()
            for stream, msg in sorted(rec.hw[k], key=_order):
                role, ident, name = stream.split("/")
                ctx.send(keys.data(sid, role, ident, name), msg, k)
            player_commands(ctx, mail, alive, k, robots)
            latency.append(time.perf_counter_ns() - t0)
            mail.advance(k + 1)
            _progress(progress, k + 1)
        for stream, msg in rec.hw.get(scn.steps, ()):  # the final truth, if recorded
            if stream.endswith("/truth"):
                ctx.send(pr.k_truth(sid), msg, scn.steps)
        stats = ctx.codec.stats(latency_ns=latency, timeouts=ctx.timeouts)
        ctx.send(pr.k_stats(sid, "sim", 0), stats, scn.steps)


if __name__ == "__main__":
    run_main(main, "ActiveSense replay player (a recorded session as the robots' hardware)")
