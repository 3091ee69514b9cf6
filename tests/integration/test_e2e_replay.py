"""`activesense replay` (real processes): a replay of a recording reproduces its estimates, and
a replay of a recording whose sensing was changed does not (so the comparison can fail)."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from sessiontools import check_mcap, run_cli

from activesense.runtime import messages as m
from activesense.runtime import scenario as sc
from activesense.runtime.summary import by_type, read

STEPS = 20
#: the recorded sensing is changed from this step on
PERTURB_FROM = 8
#: step period of the rewritten recording's stamps (for --pace recorded), s
PERIOD = 0.1
COMPARED = {
    "target_belief": ("x_post", "P_post", "x_pred", "P_pred", "cs"),
    "posterior": ("x", "P"),
    "command": ("position",),
}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "rec"
    r = run_cli("run", "default", "--steps", STEPS, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    return out / "session.mcap"


def _estimates(path: Path) -> dict:
    """(type, sender, step) -> message, for the compared types."""
    t = by_type(read(path, types=set(COMPARED), viz=False)["wire"])
    return {(typ, s, k): es[0].msg for typ in COMPARED for (s, k), es in t[typ].items()}


def _diffs(a: dict, b: dict) -> dict:
    """step -> max abs difference over every compared field of every message."""
    assert set(a) == set(b)
    out: dict = {}
    for key, x in a.items():
        y = b[key]
        d = max(
            float(np.max(np.abs(np.asarray(getattr(x, f)) - np.asarray(getattr(y, f))), initial=0))
            for f in COMPARED[key[0]]
        )
        out[key[2]] = max(out.get(key[2], 0.0), d)
    return out


def test_replay_reproduces_the_recorded_estimates(recording, tmp_path):
    out = tmp_path / "replay"
    r = run_cli("replay", recording, "--out", out, "--json", "--check")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout)
    assert res["steps"] == STEPS and res["reproduced"] is True
    assert res["max_abs"] <= 1e-9
    assert set(res["max"]) >= {"target.x_post", "posterior.P", "command.0", "command.2"}
    assert json.loads((out / "replay_compare.json").read_text())["max_abs"] == res["max_abs"]
    assert (out / "replay_compare.csv").read_text().count("\n") == STEPS + 1

    scn = sc.load(out / "scenario.json")
    check_mcap(out / "session.mcap", scn)  # a complete session of its own
    # independently of the command's comparison: every estimate of every step
    a, b = _estimates(recording), _estimates(out / "session.mcap")
    assert len(a) == STEPS * (2 + 3)
    diffs = _diffs(a, b)
    assert sorted(diffs) == list(range(STEPS)) and max(diffs.values()) <= 1e-9
    sid = {env.session for _, env in read(out / "session.mcap", viz=False)["wire"]}
    sid0 = {env.session for _, env in read(recording, viz=False)["wire"]}
    assert len(sid) == 1 and sid != sid0  # a fresh session id


def _rewrite(src: Path, dst: Path, scenario_json: str) -> None:
    """A copy of ``src`` with robot 0's target ranges lengthened by 0.5 m from PERTURB_FROM on,
    the hardware and truth stamps of step k set to k * PERIOD, and the scenario as the
    metadata record (no scenario.json beside it)."""
    dst.parent.mkdir(parents=True)
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        w.add_metadata("activesense.scenario", {"json": scenario_json})
        schemas, channels = {}, {}
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None, channel.topic
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            data = msg.data
            topic = channel.topic.split("/", 2)[2] if channel.topic[0] != "/" else ""
            if topic.startswith("hw/") or topic == "sim/0/truth":
                env = m.unpack(data)
                obj = env.msg
                if topic == "hw/0/sensing" and env.step >= PERTURB_FROM:
                    assert obj.target.size == 1  # robot 0 measures distance
                    obj = dataclasses.replace(obj, target=obj.target + 0.5)
                stamp = 1_700_000_000_000_000_000 + int(env.step * PERIOD * 1e9)
                data = m.encode(
                    obj, session=env.session, step=env.step, sender=env.sender, stamp=stamp
                )
            w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()


def test_replay_of_changed_sensing_differs_from_the_recording(recording, tmp_path):
    changed = tmp_path / "changed" / "session.mcap"
    _rewrite(recording, changed, (recording.parent / "scenario.json").read_text())
    assert not (changed.parent / "scenario.json").exists()
    out = tmp_path / "replay"
    r = run_cli("replay", changed, "--out", out, "--pace", "recorded", "--check")
    assert r.returncode == 3, r.stderr[-3000:]  # --check: differences above --tol
    assert "DIFFERS" in r.stdout
    assert "replay [" in r.stderr and f"{STEPS}/{STEPS}" in r.stderr  # progress
    res = json.loads((out / "replay_compare.json").read_text())
    assert res["reproduced"] is False and res["max_abs"] > 1e-3
    assert res["max"]["target.x_post"] > 1e-3 and res["max"]["command.0"] > 1e-3

    # what the replay computed against what the (changed) recording says it computed: equal
    # before the change, different from it on
    diffs = _diffs(_estimates(changed), _estimates(out / "session.mcap"))
    assert max(diffs[k] for k in range(PERTURB_FROM)) <= 1e-9
    assert min(diffs[k] for k in range(PERTURB_FROM, STEPS)) > 1e-6

    # --pace recorded: the steps kept the recorded spacing (sleeps can only make them later)
    t = by_type(read(out / "session.mcap", types={"truth"}, viz=False)["wire"])
    stamps = [t["truth"][("sim/0", k)][0].stamp for k in range(STEPS)]
    assert all(b - a >= PERIOD * 1e9 * 0.95 for a, b in zip(stamps, stamps[1:], strict=False))


def test_a_recording_of_the_protocol_before_sensing_is_refused_by_name(recording, tmp_path):
    """A recording whose hardware streams are hw/<i>/odometry and hw/<i>/measurements (the
    protocol before one ``sensing`` message a robot a step) stops the replay with exit code 2
    and says why, instead of "no hardware messages"."""
    old = tmp_path / "old" / "session.mcap"
    old.parent.mkdir()
    with open(recording, "rb") as f, open(old, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        w.add_metadata(
            "activesense.scenario", {"json": (recording.parent / "scenario.json").read_text()}
        )
        schemas, channels = {}, {}
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None, channel.topic
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            topic = channel.topic
            if "/hw/" in topic:
                topic = topic.replace("/sensing", "/odometry")
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, 0)
        w.finish()
    r = run_cli("replay", old, "--out", tmp_path / "replay")
    assert r.returncode == 2, r.stderr[-3000:]
    assert "earlier version" in r.stderr and "hw/<i>/sensing" in r.stderr, r.stderr[-3000:]
    assert not (tmp_path / "replay" / "session.mcap").exists()  # nothing started
