"""Recording segments without a session: their names (session.mcap, session.1.mcap, ...), the
segment a respawned recorder writes, and a recording of several segments read back (one cut
short by a killed recorder, read up to its last closed chunk), merged by log time, with the
summary of what was lost."""

import json
from typing import Any

import numpy as np
import pytest

from activesense.runtime import messages as m
from activesense.runtime import sessionfile as sf
from activesense.runtime.mcaplog import VIZ_SPOOL_SUFFIX, SessionLog
from activesense.runtime.recorder import open_segment
from activesense.runtime.summary import read, summarize

SID = "s"
ROBOTS = (0, 1)


# --------------------------------------------------------------------------------------------
# Names
# --------------------------------------------------------------------------------------------


def test_segment_names(tmp_path):
    first = tmp_path / "session.mcap"
    assert sf.segment_path(first, 0) == first
    assert sf.segment_path(first, 1) == tmp_path / "session.1.mcap"
    assert sf.segment_path(first, 12) == tmp_path / "session.12.mcap"
    assert sf.segment_path(tmp_path / "run.mcap", 2) == tmp_path / "run.2.mcap"
    for bad in (-1, True, 1.0, "1"):
        with pytest.raises(ValueError, match=f"segment index {bad!r}"):
            sf.segment_path(first, bad)


def test_segments_are_listed_by_index_and_others_ignored(tmp_path):
    assert sf.segments(tmp_path) == []
    names = ["session.2.mcap", "session.mcap", "session.10.mcap", "session.1.mcap"]
    ignored = [
        "session.01.mcap",  # a leading zero: not a name the recorder writes
        "session.x.mcap",
        "session.0.mcap",
        "session.mcap" + VIZ_SPOOL_SUFFIX,
        "session.1.mcap" + VIZ_SPOOL_SUFFIX,
        "other.1.mcap",
        "session.1.mcap.bak",
    ]
    for name in names + ignored:
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "session.3.mcap").mkdir()  # not a file
    want = [tmp_path / n for n in ("session.mcap", "session.1.mcap", "session.2.mcap")]
    want.append(tmp_path / "session.10.mcap")
    assert sf.segments(tmp_path) == want  # the folder
    assert sf.segments(tmp_path / "session.mcap") == want  # the first segment
    assert sf.segments(tmp_path / "session.2.mcap") == [tmp_path / "session.2.mcap"]  # alone
    assert sf.segments(tmp_path / "other.mcap") == [tmp_path / "other.1.mcap"]


def test_the_next_segment_follows_the_last_and_is_never_an_existing_file(tmp_path):
    first = tmp_path / "session.mcap"
    assert sf.next_segment(first) == first
    first.write_bytes(b"")
    assert sf.next_segment(first) == tmp_path / "session.1.mcap"
    (tmp_path / "session.2.mcap").write_bytes(b"")  # session.1.mcap gone: still after the last
    assert sf.next_segment(first) == tmp_path / "session.3.mcap"
    first.unlink()
    assert sf.next_segment(first) == tmp_path / "session.3.mcap"


def test_the_recorder_opens_session_mcap_first_then_the_next_segment(tmp_path):
    # a first run: session.mcap; segments an earlier session left in the folder are removed
    for name in ("session.mcap", "session.1.mcap", "session.2.mcap"):
        (tmp_path / name).write_bytes(b"old")
        (tmp_path / (name + VIZ_SPOOL_SUFFIX)).write_bytes(b"old")
    (tmp_path / "keep.1.mcap").write_bytes(b"other")
    assert open_segment(tmp_path, 0) == (tmp_path / "session.mcap", [])
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "keep.1.mcap",
        "session.mcap",
        "session.mcap" + VIZ_SPOOL_SUFFIX,
    ]
    # a respawn: the next segment; the earlier ones untouched, those with a spool left behind
    # (never drawn) to be drawn into the new one
    path, earlier = open_segment(tmp_path, 1)
    assert (path, earlier) == (tmp_path / "session.1.mcap", [tmp_path / "session.mcap"])
    assert (tmp_path / "session.mcap").read_bytes() == b"old"
    path.write_bytes(b"")  # the second run wrote and finished it (no spool left)
    assert open_segment(tmp_path, 2) == (tmp_path / "session.2.mcap", [tmp_path / "session.mcap"])


# --------------------------------------------------------------------------------------------
# A recording of several segments
# --------------------------------------------------------------------------------------------


def _step(log: SessionLog, k: int, t0: int, rng) -> None:
    """Every drawn message of step k (truth, joint posterior, target belief, commands) at log
    times t0, t0 + 1, ..."""
    A, B = rng.standard_normal((6, 6)), rng.standard_normal((4, 4))
    msgs: list[tuple[str, Any]] = [
        ("sim/0/truth", m.Truth(ids=np.arange(2), poses=rng.standard_normal((2, 3)),
                                target=rng.standard_normal(4))),
        ("fusion/0/posterior", m.Posterior(ids=np.arange(2), x=rng.standard_normal((2, 3)),
                                           P=A @ A.T + np.eye(6), accepted=0, rejected=0)),
        ("fusion/0/target", m.TargetBelief(
            x_post=rng.standard_normal(4), P_post=B @ B.T + np.eye(4), x_pred=np.zeros(4),
            P_pred=np.eye(4), order=np.arange(2), cs=np.zeros((2, 2)), objective0=1.0,
            max_sweeps=4, rtol=0.01, ids=np.arange(2), x=np.zeros((2, 3)),
            P=np.stack([np.eye(3)] * 2))),
    ] + [(f"robot/{i}/command", m.Command(position=np.array([i, k], dtype=float)))
         for i in ROBOTS]  # fmt: skip
    for j, (stream, msg) in enumerate(msgs):
        sender = stream.rsplit("/", 1)[0]
        payload = m.encode(msg, session=SID, step=k, sender=sender, stamp=t0 + j)
        log.record(f"activesense/{SID}/{stream}", m.unpack(payload), payload, t0 + j)


def _stats(log: SessionLog, k: int, t0: int) -> None:
    senders = ["sim/0", "fusion/0", "recorder/0"] + [f"robot/{i}" for i in ROBOTS]
    for j, sender in enumerate(senders):
        none = np.zeros(0, dtype=np.int64)
        st = m.Stats(
            sent=1, received=1, rejected=0, reasons="{}", timeouts=0, late=0, cpu_s=0.0,
            latency_ns=none, sweeps=none,
        )  # fmt: skip
        payload = m.encode(st, session=SID, step=k, sender=sender, stamp=t0 + j)
        log.record(f"activesense/{SID}/{sender}/stats", m.unpack(payload), payload, t0 + j)


SCENARIO = json.dumps({"name": "unit", "steps": 10})


@pytest.fixture
def killed_then_respawned(tmp_path):
    """Segment 0: steps 0-4, a chunk closed after step 2, then killed (no finish(): steps 3-4
    were in its open chunk); segment 1, the respawned recorder's: steps 7-9, the statistics,
    finished. Steps 5-6 were never received (its start-up)."""
    rng = np.random.default_rng(3)
    s = 1_000_000_000
    first = tmp_path / "session.mcap"
    dead = SessionLog(first, scenario_json=SCENARIO, flush_after=3600.0)
    for k in range(5):
        _step(dead, k, (k + 1) * s, rng)
        if k == 2:
            dead.mcap.flush()  # a closed chunk, in the kernel
    dead._spool.flush()  # a killed recorder leaves its spool behind (partly written)
    path, earlier = open_segment(tmp_path, 1)
    log = SessionLog(path, scenario_json=SCENARIO, earlier=earlier)
    for k in range(7, 10):
        _step(log, k, (k + 1) * s, rng)
    _stats(log, 10, 11 * s)
    log.finish()
    return tmp_path


def test_several_segments_read_as_one_recording(killed_then_respawned):
    d = killed_then_respawned
    assert sf.segments(d) == [d / "session.mcap", d / "session.1.mcap"]
    rec = sf.read(d, hardware=False)
    got = [0, 1, 2, 7, 8, 9]
    assert sorted(rec.truth) == sorted(rec.posterior) == sorted(rec.belief) == got
    assert {i: sorted(c) for i, c in rec.commands.items()} == dict.fromkeys(ROBOTS, got)
    assert set(rec.stats) == {"sim/0", "fusion/0", "recorder/0", "robot/0", "robot/1"}
    assert rec.scenario == json.loads(SCENARIO)
    assert [(s.path.name, s.finished) for s in rec.segments] == [
        ("session.mcap", False),
        ("session.1.mcap", True),
    ]
    assert rec.segments[0].end  # how the torn one ended
    assert rec.estimated_steps == 3
    # the same from the first segment's path; a later segment alone is only itself
    assert sorted(sf.read(d / "session.mcap", hardware=False).truth) == [0, 1, 2, 7, 8, 9]
    assert sorted(sf.read(d / "session.1.mcap", hardware=False).truth) == [7, 8, 9]


def test_the_new_segment_draws_the_killed_ones_visualization(killed_then_respawned):
    d = killed_then_respawned
    assert not (d / ("session.mcap" + VIZ_SPOOL_SUFFIX)).exists()
    got = {}
    for _, ch, msg in sf.iter_segment(sf.Segment(d / "session.1.mcap")):
        if ch.message_encoding == "json":
            got.setdefault(ch.topic, []).append(json.loads(msg.data))
    assert len(got["/viz/truth"]) == 6  # steps 0-2 from the killed segment, 7-9 its own
    assert [o["step"] for o in got["/plot/trace"]] == [0, 1, 2, 7, 8, 9]
    enc = {ch.message_encoding for _, ch, _ in sf.iter_segment(sf.Segment(d / "session.mcap"))}
    assert enc == {"msgpack"}


def test_segments_are_merged_by_log_time(tmp_path):
    """Two finished segments whose messages interleave in time come out in log time order."""
    rng = np.random.default_rng(4)
    s = 1_000_000_000
    a = SessionLog(tmp_path / "session.mcap", defer_viz=False)
    b = SessionLog(tmp_path / "session.1.mcap", defer_viz=False)
    for k in range(6):
        _step(a if k % 2 == 0 else b, k, (k + 1) * s, rng)
    a.finish()
    b.finish()
    wire = read(tmp_path, viz=False)["wire"]
    assert [env.step for _, env in wire if env.type == "truth"] == list(range(6))
    stamps = [env.stamp for _, env in wire]
    assert stamps == sorted(stamps)


def test_the_summary_says_what_the_recording_lost(killed_then_respawned):
    d = killed_then_respawned
    summary = summarize(d)
    rec = summary["recording"]
    assert [(g["file"], g["finished"]) for g in rec["segments"]] == [
        ("session.mcap", False),
        ("session.1.mcap", True),
    ]
    assert rec["segments"][0]["wire_log_time_ns"] == [1_000_000_000, 3_000_000_004]
    assert rec["truncated"] == ["session.mcap"]
    assert rec["gaps_ms"] == [pytest.approx(5000.0, abs=0.1)]  # 3 s + 4 ns -> 8 s
    assert rec["end_step"] == 10 and rec["end_recorded"]
    assert rec["missing_steps"] == [[3, 6]] and rec["missing_count"] == 4
    assert rec["stats_missing"] == []
    assert summary["steps"] == 6


def test_missing_steps_count_a_robots_lost_command_but_not_a_robot_that_left(tmp_path):
    rng = np.random.default_rng(5)
    log = SessionLog(tmp_path / "session.mcap", defer_viz=False)
    for k in range(6):
        _step(log, k, (k + 1) * 1_000_000_000, rng)
    log.finish()
    from activesense.runtime.summary import SUMMARY_TYPES, by_type, recording_losses

    wire = read(tmp_path, types=SUMMARY_TYPES, viz=False)["wire"]
    # robot 1's command of step 2 lost; robot 0 leaves after step 3 (no command since)
    wire = [
        (t, e)
        for t, e in wire
        if not (e.type == "command" and (e.sender, e.step) == ("robot/1", 2))
        and not (e.type == "command" and e.sender == "robot/0" and e.step > 3)
    ]
    losses = recording_losses(by_type(wire), [], 6)
    assert losses["missing_steps"] == [[2, 2]]
    assert losses["end_recorded"] is False and losses["truncated"] == []
    assert losses["stats_missing"] == ["fusion/0", "recorder/0", "robot/0", "robot/1", "sim/0"]
