"""The recorder process: every wire message of the session into DIR/session.mcap.

Subscribes to every data key of the session through a FIFO channel that it empties every
``BATCH_TICK_S`` (no Python on Zenoh's threads, one wake-up per batch: it is off the step's
critical path), validates each envelope (rejecting and counting what fails) and writes each
message verbatim on its key as it takes it (:class:`~activesense.runtime.mcaplog.SessionLog`:
chunks closed at 1 MiB or 0.5 s, so a SIGKILL loses at most about 0.6 s and leaves a file
readable up to its last closed chunk). The Foxglove visualization (truth, posterior, target
belief, command: only their bodies are decoded) is drawn when the file is finished, from the
messages spooled for it; with a live view, as they arrive. The resolved scenario goes into the
file first, as the metadata record ``activesense.scenario`` (key ``json``). It stops when every
process has sent its end-of-session statistics, or on SIGINT/SIGTERM; in both cases it first
writes what is still on its way (until ``QUIET_TICKS`` empty batch ticks, at most ``DRAIN_S``),
then finishes the file (summary, statistics, indexes).

With ``ACTIVESENSE_LIVE=HOST:PORT`` in its environment it also serves the visualization live
over the Foxglove WebSocket protocol (:mod:`activesense.runtime.live`).

Segments: the launcher respawns a recorder that fails (``[respawn] recorder``), with its
restart count in the environment (:func:`activesense.runtime.mailbox.restarts`). A first run
writes DIR/session.mcap (and removes segments ``session.<n>.mcap`` an earlier session left in
DIR); a respawned one never touches the earlier segments: it writes the next one,
``session.1.mcap``, ``session.2.mcap``, ... (:func:`~activesense.runtime.sessionfile.next_segment`),
from what it receives from then on. The messages sent while no recorder ran are lost (the
readers say which steps: :func:`activesense.runtime.summary.recording_losses`). A killed
segment's visualization, never drawn (its spool is left behind), is drawn into the new segment
when that one is finished, from the killed segment's readable wire messages
(:class:`~activesense.runtime.mcaplog.SessionLog` ``earlier``).

    python -m activesense.runtime.recorder --scenario S.json --session ID --out DIR --connect ...
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

from activesense.runtime import keys
from activesense.runtime import messages as m
from activesense.runtime import scenario as scmod
from activesense.runtime import sessionfile as sf
from activesense.runtime.bus import BATCH_TICK_S
from activesense.runtime.mailbox import restarts
from activesense.runtime.mcaplog import VIZ_SPOOL_SUFFIX, SessionLog
from activesense.runtime.process import Context, ProcessConfig, run_main

MCAP_NAME = sf.MCAP_NAME
#: environment variable that turns the live view on: HOST:PORT (loopback only)
LIVE_ENV = "ACTIVESENSE_LIVE"
#: at the end (every statistics seen, or SIGINT/SIGTERM), messages already on their way are
#: still written for at most this long, s
DRAIN_S = 1.0
#: ... until this many batch ticks in a row bring nothing
QUIET_TICKS = 3


def expected_stats(scn) -> set[str]:
    """Senders whose end-of-session statistics the recorder waits for. (Named here, not with
    :mod:`activesense.runtime.protocol`, which loads the numerical stack: a respawned
    recorder's start-up is the gap in the recording.)"""
    return {f"robot/{i}" for i in scn.robot_ids} | {"sim/0", "fusion/0"}


#: niceness of the recorder: it is off the step's critical path, so on a machine with few
#: cores it yields to the processes that are on it (it catches up between steps)
NICENESS = 10


class _StopFlag:
    """SIGINT/SIGTERM set a flag instead of raising, so that no write is cut in the middle
    and the file is always finished."""

    def __init__(self):
        self.signum: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:
        self.signum = signum


def scenario_text(config: ProcessConfig, scn) -> str:
    """The resolved scenario as JSON text: the launcher's file verbatim, or a TOML one as the
    JSON of the loaded scenario."""
    path = Path(config.scenario)
    if path.suffix == ".json" and path.is_file():
        return path.read_text()
    return json.dumps(scmod.to_dict(scn), indent=2) + "\n"


def _spool_of(path: Path) -> Path:
    return path.with_name(path.name + VIZ_SPOOL_SUFFIX)


def open_segment(out: Path, restart: int) -> tuple[Path, list[Path]]:
    """The segment this run of the recorder writes, and the earlier segments whose
    visualization was never drawn (they left their spool behind). ``restart``: the launcher's
    restart count, 0 on a first run (which writes ``session.mcap`` and removes any
    ``session.<n>.mcap``, with their spools, left in ``out`` by an earlier session)."""
    first = Path(out) / MCAP_NAME
    if restart == 0:
        for old in sf.segments(first)[1:]:
            old.unlink(missing_ok=True)
            _spool_of(old).unlink(missing_ok=True)
        return first, []
    earlier = [p for p in sf.segments(first) if _spool_of(p).exists()]
    return sf.next_segment(first), earlier


def _open_live(ctx: Context):
    endpoint = os.environ.get(LIVE_ENV)
    if not endpoint:
        return None
    try:
        from activesense.runtime.live import open_live

        live = open_live(endpoint)
    except Exception as exc:  # noqa: BLE001 - no live view, the recording goes on
        ctx.log.error("live view on %s not started: %s: %s", endpoint, type(exc).__name__, exc)
        return None
    ctx.log.info("live Foxglove view on ws://%s", endpoint)
    return live


def main(config: ProcessConfig) -> None:
    stop = _StopFlag()
    try:
        os.nice(NICENESS)
    except OSError:  # pragma: no cover - not permitted: run at normal priority
        pass
    with Context("recorder", config) as ctx:
        scn, sid = ctx.scn, config.session
        live = _open_live(ctx)
        path, earlier = open_segment(Path(config.out), restarts())
        if path.name != MCAP_NAME:
            ctx.log.warning(
                "restarted (%d): writing %s; the messages before it are lost", restarts(), path
            )
        log = SessionLog(path, scenario_json=scenario_text(config, scn), live=live, earlier=earlier)
        want = expected_stats(scn)
        seen: set[str] = set()

        def refuse(row, exc: ValueError) -> None:
            ctx.codec.reject(str(exc))

        def handle(batch) -> None:
            # the envelopes are validated here; bodies by their receivers (and by the
            # visualization, for the few types it draws); the batch is written in one loop
            decode, rows = ctx.codec.decode, []
            for key, payload in batch:
                env = decode(payload, body=False)
                if env is not None:
                    rows.append((key, env, payload, time.time_ns()))
            for _, env, _, _ in log.record_many(rows, refuse):
                if env.type == m.Stats.TYPE:
                    seen.add(env.sender)

        try:
            box = ctx.bus.batches(keys.session_all(sid))
            ctx.announce()
            limit = time.monotonic() + scn.startup_timeout + scn.steps * scn.step_timeout * 4
            while not want <= seen and stop.signum is None and time.monotonic() < limit:
                batch = box.take()
                handle(batch)
                if not batch:
                    log.tick()
                    time.sleep(BATCH_TICK_S)
            # what is already on its way is still written: the last statistics need not be the
            # last message (another key's sample, e.g. the sim's closing truth, may be a batch
            # behind them), so the recorder stops after QUIET_TICKS empty ticks, at most DRAIN_S
            drain_until, quiet = time.monotonic() + DRAIN_S, 0
            while quiet < QUIET_TICKS and time.monotonic() < drain_until:
                batch = box.take()
                handle(batch)
                quiet = 0 if batch else quiet + 1
                if not batch:
                    time.sleep(BATCH_TICK_S)
            if stop.signum is None and not want <= seen:
                ctx.log.error("stopped without the statistics of %s", sorted(want - seen))
        finally:
            payload = m.encode(ctx.codec.stats(), session=sid, step=scn.steps, sender=ctx.name)
            key = keys.data(sid, "recorder", 0, "stats")
            log.record(key, m.unpack(payload), payload, time.time_ns())
            log.finish()
            if log.live_error:
                ctx.log.error("live view stopped: %s", log.live_error)
            if log.viz.late:
                ctx.log.warning("%d messages arrived after their step's plots", log.viz.late)
    if stop.signum is not None:
        raise KeyboardInterrupt(f"signal {stop.signum}")  # run_main exits 130


if __name__ == "__main__":
    run_main(main, "ActiveSense session recorder (MCAP)")
