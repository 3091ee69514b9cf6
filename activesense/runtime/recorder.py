"""The recorder process: every wire message of the session into DIR/session.mcap.

Subscribes to every data key of the session, validates each message (rejecting and counting
what fails), writes it verbatim on its key and its Foxglove visualization, and stops when
every process has sent its end-of-session statistics (or on SIGINT/SIGTERM). The file is
finished in every case.

    python -m activesense.runtime.recorder --scenario S.json --session ID --out DIR --connect ...
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from activesense.runtime import keys
from activesense.runtime import messages as m
from activesense.runtime import protocol as pr
from activesense.runtime.bus import Inbox
from activesense.runtime.mcaplog import SessionLog
from activesense.runtime.process import Context, ProcessConfig, run_main

MCAP_NAME = "session.mcap"


def expected_stats(scn) -> set[str]:
    return {pr.sender("robot", i) for i in scn.robot_ids} | {
        pr.sender(*pr.SIM),
        pr.sender(*pr.FUSION),
    }


#: niceness of the recorder: it is off the step's critical path, so on a machine with few
#: cores it yields to the processes that are on it (it catches up between steps)
NICENESS = 10


def main(config: ProcessConfig) -> None:
    try:
        os.nice(NICENESS)
    except OSError:  # pragma: no cover - not permitted: run at normal priority
        pass
    with Context("recorder", config) as ctx:
        scn, sid = ctx.scn, config.session
        log = SessionLog(Path(config.out) / MCAP_NAME, defer_viz=True)
        try:
            box = Inbox()
            ctx.bus.subscribe(keys.session_all(sid), lambda k, p: box.put((k, p)))
            ctx.announce()
            want = expected_stats(scn)
            seen: set[str] = set()
            limit = time.monotonic() + scn.startup_timeout + scn.steps * scn.step_timeout * 4
            while not want <= seen and time.monotonic() < limit:
                item = box.get(time.monotonic() + 1.0)
                if item is None:
                    continue
                key, payload = item
                # the envelope is validated here; bodies by their receivers (and by the
                # visualization, for the few types it draws)
                env = ctx.codec.decode(payload, body=False)
                if env is None:
                    continue
                try:
                    log.record(key, env, payload, time.time_ns())
                except ValueError as exc:
                    ctx.codec.reject(str(exc))
                    continue
                if env.type == m.Stats.TYPE:
                    seen.add(env.sender)
            if not want <= seen:
                ctx.log.error("stopped without the statistics of %s", sorted(want - seen))
        finally:
            payload = m.encode(ctx.codec.stats(), session=sid, step=scn.steps, sender=ctx.name)
            log.record(pr.k_stats(sid, "recorder", 0), m.unpack(payload), payload, time.time_ns())
            log.finish()


if __name__ == "__main__":
    run_main(main, "ActiveSense session recorder (MCAP)")
