"""A distributed session (real processes, real Zenoh on loopback) equals its --inprocess twin."""

import json
import os

import numpy as np
import pytest
from sessiontools import check_mcap, run_cli

from activesense.runtime import scenario as sc
from activesense.runtime.summary import by_type, read

STEPS = 12
COMPARED = {
    "relative_pose": ("x", "P"),
    "posterior": ("x", "P"),
    "robot_poses": ("x", "P"),
    "target_belief": ("x_post", "P_post", "x_pred", "P_pred", "cs", "ids", "x", "P"),
    "proposal": ("s", "ss", "objective", "prev_objective", "sweep", "turn", "done"),
    "command": ("position",),
    "robot_report": ("pose", "cov", "phi", "rel", "target", "landmarks"),
}


def _twins(base, name, steps):
    dist, inproc = base / "dist", base / "inproc"
    r1 = run_cli("run", name, "--steps", steps, "--seed", 5, "--out", dist, "--quiet")
    assert r1.returncode == 0, r1.stderr
    r2 = run_cli(
        "run", name, "--steps", steps, "--seed", 5, "--out", inproc, "--quiet", "--inprocess"
    )
    assert r2.returncode == 0, r2.stderr
    return dist, inproc


@pytest.fixture(scope="module")
def twin_runs(tmp_path_factory):
    return _twins(tmp_path_factory.mktemp("twins"), "default", STEPS)


def _assert_same(dist, inproc, steps):
    a = by_type(read(dist / "session.mcap")["wire"])
    b = by_type(read(inproc / "session.mcap")["wire"])
    compared = 0
    for typ, fields in COMPARED.items():
        assert set(a[typ]) == set(b[typ]), f"{typ}: different (sender, step) sets"
        for key in a[typ]:
            ea, eb = a[typ][key], b[typ][key]
            assert len(ea) == len(eb), (typ, key)
            for x, y in zip(ea, eb, strict=True):
                for f in fields:
                    va, vb = getattr(x.msg, f), getattr(y.msg, f)
                    np.testing.assert_allclose(
                        va, vb, rtol=0, atol=1e-9, err_msg=f"{typ}.{f} {key}"
                    )
                    compared += 1
    assert {k for _, k in a["command"]} == set(range(steps))
    return compared


def test_distributed_equals_inprocess_at_every_step(twin_runs):
    compared = _assert_same(*twin_runs, STEPS)
    assert compared > STEPS * 3 * 5


def test_the_python_codec_path_gives_the_same_session(tmp_path, twin_runs):
    """Every process on the Python path of the codec (``ACTIVESENSE_WIRE=0``: as installed
    without a C compiler): the same session, message for message, as the compiled path's."""
    out = tmp_path / "python-path"
    env = dict(os.environ, ACTIVESENSE_WIRE="0")
    r = run_cli("run", "default", "--steps", STEPS, "--seed", 5, "--out", out, "--quiet", env=env)
    assert r.returncode == 0, r.stderr
    assert _assert_same(out, twin_runs[1], STEPS) > STEPS * 3 * 5


def test_formation_distributed_equals_inprocess(tmp_path):
    dist, inproc = _twins(tmp_path, "formation", 6)
    assert _assert_same(dist, inproc, 6) > 6 * 3 * 3


def test_distributed_session_log_is_complete(twin_runs):
    dist, inproc = twin_runs
    scn = sc.load(dist / "scenario.json")
    check_mcap(dist / "session.mcap", scn)
    check_mcap(inproc / "session.mcap", scn, recorder=False)


def test_summary_has_every_figure(twin_runs):
    dist, _ = twin_runs
    s = json.loads((dist / "summary.json").read_text())
    assert s["steps"] == STEPS and s["mode"] == "distributed"
    assert np.isfinite(s["target_rmse"]) and s["target_final_trace"] > 0
    assert set(s["cl_rmse"]) == {"0", "1", "2"}
    assert 0 < s["latency_ms"]["median"] <= s["latency_ms"]["p99"]
    assert set(s["messages"]) == {
        "sim/0",
        "fusion/0",
        "recorder/0",
        "robot/0",
        "robot/1",
        "robot/2",
    }
    assert all(v["rejected"] == 0 and v["timeouts"] == 0 for v in s["messages"].values())
    assert 1 <= s["sweeps"]["mean"] <= 4
