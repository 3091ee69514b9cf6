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
    # one odometry message and one propagation per step and robot (counted after warm-up)
    assert abs(robot["decode odometry"]["calls_per_step"] - 1.0) < 1e-9
    assert abs(robot["robot.propagate"]["calls_per_step"] - 1.0) < 1e-9
    assert abs({r["function"]: r for r in kinds["fusion"]["rows"]}["fusion.step"]["calls_per_step"]
               - 1.0) < 1e-9  # fmt: skip
    # the mailbox's take-in contains its decode
    assert (
        robot["mailbox put (incl. its decode)"]["us_per_step"]
        >= robot["decode odometry"]["us_per_step"]
    )


def test_bench_profile_timers_rejects_bad_steps(tmp_path):
    res = run_cli("bench", "profile", "--timers", "--steps", 0, "--out", tmp_path, "--quiet")
    assert res.returncode == 2
    assert "--steps" in res.stderr
