"""``activesense bench profile --timers``: every process of a real session times its functions."""

import json

from sessiontools import run_cli

STEPS = 12


def test_bench_profile_timers_reports_every_process_kind(tmp_path):
    out = tmp_path / "prof"
    res = run_cli("bench", "profile", "--timers", "--robots", 2, "--steps", STEPS, "--out", out,
                  "--quiet", timeout=180)  # fmt: skip
    assert res.returncode == 0, res.stderr
    doc = json.loads((out / "timers.json").read_text())
    kinds = doc["kinds"]
    assert set(kinds) == {"recorder", "fusion", "sim", "robot"}
    assert kinds["robot"]["processes"] == 2
    for kind, r in kinds.items():
        assert r["main_us_per_step"] > 0, kind
        names = {row["function"]: row for row in r["rows"]}
        assert all(row["us_per_call"] >= 0 for row in r["rows"])
        if kind != "recorder":  # the recorder decodes envelopes only, and publishes nothing
            assert names["publish (Zenoh put)"]["calls_per_step"] > 0, kind
    robot = {row["function"]: row for row in kinds["robot"]["rows"]}
    # one sensing message and one propagation per step and robot (counted after warm-up)
    assert abs(robot["decode sensing"]["calls_per_step"] - 1.0) < 1e-9
    assert abs(robot["robot.propagate"]["calls_per_step"] - 1.0) < 1e-9
    assert abs({r["function"]: r for r in kinds["fusion"]["rows"]}["fusion.step"]["calls_per_step"]
               - 1.0) < 1e-9  # fmt: skip
    # the mailbox's take-in contains its decode (the compiled mailbox's: its waits)
    take_in = (
        robot.get("mailbox put (incl. its decode)")
        or robot["mailbox wait_one (C: take-in, decode, wake-up)"]
    )
    assert take_in["us_per_step"] >= robot["decode sensing"]["us_per_step"]


def test_bench_profile_timers_rejects_bad_steps(tmp_path):
    res = run_cli("bench", "profile", "--timers", "--steps", 0, "--out", tmp_path, "--quiet")
    assert res.returncode == 2
    assert "--steps" in res.stderr


def _perf_usable() -> bool:
    """Linux perf is installed and may sample the whole machine here."""
    import shutil
    import subprocess

    perf = shutil.which("perf")
    if perf is None:
        return False
    probe = subprocess.run([perf, "record", "-a", "-q", "-o", "/dev/null", "--", "true"],
                           capture_output=True)  # fmt: skip
    return probe.returncode == 0


def test_bench_profile_perf_splits_every_process_kind_by_library(tmp_path):
    """``--perf``: perf samples the whole machine while a session runs; every kind of the
    session's processes is found in the samples, with its CPU split by thread and library."""
    import pytest

    if not _perf_usable():
        pytest.skip("Linux perf is not installed or may not sample the machine here")
    out = tmp_path / "perf"
    res = run_cli("bench", "profile", "--perf", "--robots", 2, "--seconds", 2, "--rate", 200,
                  "--out", out, timeout=240)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "ms/s" in res.stdout and "zenoh" in res.stdout
    doc = json.loads((out / "perf.json").read_text())
    kinds = doc["kinds"]
    assert {"recorder", "fusion", "sim", "robot", "launcher"} <= set(kinds), sorted(kinds)
    assert sum(k["samples"] for k in kinds.values()) == doc["samples"] > 0
    for kind in ("recorder", "fusion", "sim", "robot"):
        r = kinds[kind]
        assert r["samples"] > 0 and r["cpu_ms_per_s"] > 0
        assert r["main"]["cpu_ms_per_s"] > 0, kind  # the Python thread ran
        for t in ("main", "other"):  # a thread's shares add up to all of its samples
            if r[t]["cpu_ms_per_s"]:
                assert abs(sum(r[t]["share"].values()) - 1.0) < 1e-9, (kind, t)
        assert r["main"]["share"].get("python", 0.0) > 0, kind  # it ran Python


def test_bench_profile_perf_and_timers_together_exit_2(tmp_path):
    res = run_cli("bench", "profile", "--perf", "--timers", "--out", tmp_path, "--quiet")
    assert res.returncode == 2
    assert "--timers and --perf" in res.stderr
