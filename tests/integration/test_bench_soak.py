"""``activesense bench soak`` on a short session: its files, their columns, an RSS sample of
every process, a verdict (the soak itself, 20,000 steps, is run by hand: docs/runtime.md, Soak)."""

import csv
import json

import pytest
from sessiontools import run_cli

from activesense.launch_scripts.benches import soak

STEPS = 300
PROCESSES = ["launcher", "recorder", "fusion", "robot/0", "robot/1", "robot/2", "sim"]


@pytest.mark.slow
def test_a_short_soak_writes_its_samples_figures_and_verdict(tmp_path):
    out = tmp_path / "soak"
    r = run_cli("bench", "soak", "--steps", STEPS, "--interval", 0.1, "--out", out, "--quiet",
                timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "soak.png").stat().st_size > 10_000
    res = json.loads((out / "soak.json").read_text())
    assert res["steps"] == STEPS and res["robots"] == 3 and res["exit"] == 0
    assert res["steps_recorded"] == STEPS
    assert set(res["memory"]) == set(PROCESSES)
    for name, d in res["memory"].items():
        assert d["samples_after_warmup"] >= 3, name
        assert d["warmup_mb"] > 10 and d["end_mb"] > 10, name
        assert d["slope_mb_per_10000"] is not None and isinstance(d["flat"], bool), name
    assert res["verdict"]["verdict"] in ("flat", "grows")
    assert res["verdict"]["growing"] == [n for n, d in res["memory"].items() if not d["flat"]]
    assert res["mcap"]["final_bytes_per_step"] > 1000
    assert res["mcap"]["running_bytes_per_step"] > 0
    for part in ("all", "first_tenth", "last_tenth"):
        assert res["latency"][part]["median_ms"] > 0
    assert res["latency"]["all"]["steps"] == STEPS
    assert res["rejected"]["total"] == 0
    assert set(res["rejected"]["processes"]) >= {"sim/0", "fusion/0", "recorder/0"}

    with open(out / "soak.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cols = [n.replace("/", "_") for n in PROCESSES]
    want = ["t_s", "step", "mcap_bytes", "spool_bytes", "latency_median_ms", "latency_max_ms"]
    want += [f"{q}_{c}" for q in ("rss_mb", "anon_mb", "cpu_s") for c in cols]
    assert set(want) <= set(rows[0]), rows[0].keys()
    running = [r for r in rows if 0 <= int(r["step"]) < STEPS]
    assert len(running) >= 5
    for c in cols:  # every process sampled while the session runs
        assert all(float(r[f"rss_mb_{c}"]) > 10 for r in running), c
    steps = [int(r["step"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] == STEPS
    assert 0 < int(rows[-1]["mcap_bytes"]) <= res["mcap"]["final_bytes"]
    cpu = [float(r[f"cpu_s_{cols[1]}"]) for r in running]  # the recorder's CPU, cumulative
    assert cpu == sorted(cpu) and cpu[-1] > cpu[0]
    assert set(res["memory_by_kind"]) == set(PROCESSES)
    assert set(res["cpu"]) == set(PROCESSES)
    assert all(d["ms_per_step"] > 0 for d in res["cpu"].values())
    assert "memory: " in r.stdout  # --quiet leaves the table out of it, only the progress


@pytest.mark.parametrize(
    "flags, word",
    [
        (["--steps", "50"], "--steps 50"),
        (["--robots", "0"], "--robots 0"),
        (["--interval", "nan"], "--interval nan"),
        (["--interval", "0"], "--interval 0"),
        (["--warmup", "0.95"], "--warmup 0.95"),
        (["--threshold-mb", "-1"], "--threshold-mb -1"),
        (["--scenario", "nope"], "nope"),
        (["--seed", "-1"], "seed"),
        (["--log-level", "LOUD"], "--log-level"),
    ],
)
def test_bad_flags_exit_2_before_any_process(tmp_path, flags, word):
    r = run_cli("bench", "soak", "--out", tmp_path / "o", *flags, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert word in r.stderr
    assert not (tmp_path / "o").exists()


def test_an_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("bench", "soak", "--out", f, timeout=60)
    assert r.returncode == 2 and "--out" in r.stderr


def test_the_analysis_of_samples():
    def sample(step, mb, pid=10):
        return {"t_s": step / 100, "step": step, "mcap_bytes": 1000 * max(step, 0),
                "spool_bytes": 0, "rss": {"a": (pid, mb * 1024, mb * 512),
                                          "b": (11, (50 + step / 1000) * 1024, 1)}}  # fmt: skip

    samples = [sample(k, 100) for k in range(-1, 1000, 50)] + [sample(1000, 300)]
    mem = soak.memory(samples, 1000, 100, 1.0)
    assert mem["a"]["flat"] is True and mem["a"]["end_mb"] == 100  # the end phase left out
    assert mem["a"]["peak_mb"] == 300
    assert mem["b"]["flat"] is False  # 1 MB per 1000 steps = 10 MB per 10,000
    assert mem["b"]["slope_mb_per_10000"] == pytest.approx(10.0)
    v = soak.verdict(mem, 1.0)
    assert v["verdict"] == "grows" and v["growing"] == ["b"]
    assert soak.mcap_figures(samples, 1000, 100, 2_000_000)["running_bytes_per_step"] == (
        pytest.approx(1000.0)
    )
    respawned = [sample(k, 100 + k, pid=10) for k in range(0, 500, 50)]
    respawned += [sample(k, 90, pid=12) for k in range(500, 1000, 50)]
    d = soak.memory(respawned, 1000, 100, 1.0)["a"]
    assert d["pids"] == [10, 12] and d["flat"] is True and d["warmup_step"] == 500
    assert soak.verdict({"a": {"flat": None}}, 1.0)["verdict"] == "not measured"


def test_memory_by_kind_adds_up_to_the_rss():
    import os

    kinds = soak.smaps_kb(os.getpid())
    rss, _ = soak.rss_kb(os.getpid())
    total = sum(v for k, v in kinds.items() if k != "anon_maps")
    assert kinds["anon_maps"] > 0 and abs(total - rss) < 0.05 * rss + 1024
