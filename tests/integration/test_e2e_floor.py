"""The transport floor of ``activesense bench runtime`` sends what a real session sends."""

import json
import math
from collections import Counter

import numpy as np
from mcap.reader import make_reader
from sessiontools import run_cli

from activesense.launch_scripts.benches import floor
from activesense.runtime import messages as m

STEPS = 14


def _wire(path):
    """(topic, step, bytes) of every wire message of a session's MCAP, read here directly."""
    out = []
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            if ch.topic.startswith("activesense/"):
                out.append((ch.topic, m.unpack(msg.data).step, len(msg.data)))
    return out


def _stream(topic: str) -> str | None:
    stream = topic.split("/")[4]
    if stream.startswith("turn-"):
        return "turn"
    if stream == "proposal":
        return "final"
    names = {"truth": "truth", "sensing": "sensing", "report": "report", "target": "belief"}
    names.update(poses="poses", posterior="posterior", command="command")
    return names.get(stream)


def test_stream_of_names_every_stream_of_the_protocol():
    sid = "activesense/s1"
    assert floor.stream_of(f"{sid}/robot/3/turn-4") == "turn"
    assert floor.stream_of(f"{sid}/robot/3/proposal") == "final"
    assert floor.stream_of(f"{sid}/hw/3/sensing") == "sensing"
    assert floor.stream_of(f"{sid}/robot/3/report") == "report"
    assert floor.stream_of(f"{sid}/robot/3/measurements") is None
    assert floor.stream_of(f"{sid}/fusion/0/target") == "belief"
    assert floor.stream_of(f"{sid}/robot/3/stats") is None


def test_the_floor_sends_the_sessions_messages_with_their_sizes(tmp_path):
    out = tmp_path / "s"
    r = run_cli("run", "--robots", 3, "--steps", STEPS, "--seed", 2, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    wire = _wire(out / "session.mcap")
    want = Counter(_stream(t) for t, k, _ in wire if k < STEPS and _stream(t))
    sizes = {}
    for t, _, n in wire:
        sizes.setdefault(_stream(t), []).append(n)

    prof = floor.session_profile(out / "session.mcap")
    assert prof["counts"] == dict(want)
    assert len(prof["sweeps"]) == STEPS
    hist = json.loads((out / "summary.json").read_text())["sweeps"]["histogram"]
    assert Counter(str(s) for s in prof["sweeps"]) == Counter(hist)
    for stream in ("belief", "posterior", "turn", "report", "command"):
        assert prof["sizes"][stream] == int(np.median(sizes[stream]))

    lat = floor.run(3, STEPS, prof, tmp_path / "floor")
    # every message of the session went over the floor's wire too, stream by stream
    got = json.loads((tmp_path / "floor" / "floor_counts.json").read_text())
    assert got == dict(want)
    assert len(lat) == STEPS - floor.WARMUP_STEPS
    assert all(math.isfinite(x) and x > 0 for x in lat)


def test_bench_runtime_prints_the_cpu_table_of_session_and_floor(tmp_path):
    """A short `bench runtime`: its JSON holds the CPU per step per kind of process of the
    session and of its floor (main and other threads), the twin's, the goal ratios computed
    from them, and what is left of the CPU budget, process by process."""
    out = tmp_path / "b"
    r = run_cli("bench", "runtime", "--sizes", 3, "--steps", 30, "--rounds", 1, "--no-realtime",
                "--out", out, "--quiet", timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "CPU per step" in r.stdout and "CPU budget" in r.stdout
    res = json.loads((out / "bench_runtime.json").read_text())
    (row,) = res["latency"]
    for side in ("cpu_session", "cpu_floor"):
        kinds = row[side]["kinds"]
        assert {"sim", "fusion", "recorder", "robot", "launcher"} <= set(kinds), (side, kinds)
        assert kinds["robot"]["count"] == 3
        for k in kinds.values():
            assert k["main_ms"] >= 0 and k["other_ms"] >= 0
            assert abs(k["total_ms"] - k["main_ms"] - k["other_ms"]) < 1e-9
        assert row[side]["total_ms"] > 0 and row[side]["deliveries_per_step"] > 0
    assert row["cpu_inprocess_ms"] > 0
    # the session's latencies over the floor's steps: its first floor.WARMUP_STEPS left out
    with open(out / "M3" / "session.mcap", "rb") as f:
        (stats,) = [
            m.unpack(msg.data).msg
            for _, ch, msg in make_reader(f).iter_messages()
            if ch.topic.endswith("/sim/0/stats")
        ]
    lat = stats.latency_ns[floor.WARMUP_STEPS :] / 1e6
    assert len(lat) == 30 - floor.WARMUP_STEPS
    assert row["distributed_median_ms"] == float(np.median(lat))
    assert row["distributed_p99_ms"] == float(np.percentile(lat, 99))
    p99 = row["distributed_p99_ms"] / (row["floor_p99_ms"] + row["inprocess_p99_ms"])
    assert abs(row["goals"]["latency_p99"] - p99) < 1e-12
    want = row["cpu_session"]["total_ms"] / (row["cpu_floor"]["total_ms"] + row["cpu_inprocess_ms"])
    assert abs(row["goals"]["cpu"] - want) < 1e-9
    left = row["cpu_left"]
    assert abs(left["excess_ms"] + left["budget_ms"] - row["cpu_session"]["total_ms"]) < 1e-9
    # the cost of a woken call: hot, after each pause slept, after the spin; printed and kept
    wake = res["wake"]
    curve = wake["curve"]
    assert [c["mode"] for c in curve] == ["sleep"] * 4 + ["spin"]
    assert [c["pause_ms"] for c in curve] == [0.1, 0.5, 2.0, 10.0, 10.0]
    for c in curve:
        assert c["us"] > 0 and abs(c["ratio"] - c["us"] / wake["hot_us"]) < 1e-9
    assert wake["after_sleep_us"] == curve[3]["us"]
    assert "ms of spinning" in r.stdout
    # which codec path ran: the compiled one where the package has it
    assert res["codec"] == ("compiled" if m.compiled_path() else "python")
    assert f"codec: the {res['codec']} path" in r.stdout


def test_bench_runtime_rounds_take_the_median_of_each_goal(tmp_path):
    """``--rounds 3``: three rounds of (session, twin, floor) at one robot count, one after the
    other; each goal ratio is the median of the three rounds' own (each computed as a single
    round's is), and every round's goals and totals are kept."""
    out = tmp_path / "b"
    r = run_cli("bench", "runtime", "--sizes", 3, "--steps", 20, "--rounds", 3, "--no-realtime",
                "--out", out, "--quiet", timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = json.loads((out / "bench_runtime.json").read_text())["latency"]
    rounds = row["rounds"]
    assert len(rounds) == 3 and (out / "M3_round2" / "summary.json").exists()
    for g in rounds:
        want = g["cpu_session_ms"] / (g["cpu_floor_ms"] + g["cpu_inprocess_ms"])
        assert abs(g["goals"]["cpu"] - want) < 1e-9
    for key in ("latency_median", "latency_p99", "cpu"):
        assert row["goals"][key] == sorted(g["goals"][key] for g in rounds)[1]
    assert "3 (median of 3)" in r.stdout


def test_bench_runtime_rejects_zero_rounds(tmp_path):
    r = run_cli("bench", "runtime", "--rounds", 0, "--out", tmp_path, "--quiet")
    assert r.returncode == 2 and "--rounds 0" in r.stderr
