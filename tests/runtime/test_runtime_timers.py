"""The per-function timers of ``bench profile --timers`` (activesense.runtime.timers)."""

import json
import types

from activesense.runtime import timers


def test_wrap_counts_calls_and_returns_what_the_function_returns():
    ns = types.SimpleNamespace(f=lambda x, y=1: x + y)
    t = timers.Timers()
    t.start()
    t.wrap(ns, "f", "f")
    assert ns.f(2, y=3) == 5 and ns.f(1) == 2
    assert t.calls == {"f": 2} and t.seconds["f"] >= 0.0


def test_wrap_counts_a_call_that_raises():
    def boom():
        raise KeyError("x")

    ns = types.SimpleNamespace(boom=boom)
    t = timers.Timers()
    t.wrap(ns, "boom")
    try:
        ns.boom()
    except KeyError:
        pass
    assert t.calls == {"boom": 1}


def test_install_is_off_without_the_environment(monkeypatch):
    monkeypatch.delenv(timers.ENV, raising=False)
    assert timers.install("robot") is None
    assert timers.dump(None, "robot", "0", 10) is None


def test_summarize_divides_by_process_steps(tmp_path):
    for ident, (s, c) in {"0": (0.004, 20), "1": (0.002, 20)}.items():
        rep = {"role": "robot", "id": ident, "steps": 10, "main_s": 0.01,
               "seconds": {"decode odometry": s}, "calls": {"decode odometry": c}}  # fmt: skip
        (tmp_path / f"robot-{ident}.json").write_text(json.dumps(rep))
    out = timers.summarize(tmp_path)["robot"]
    assert out["processes"] == 2
    assert abs(out["main_us_per_step"] - 1000.0) < 1e-9  # 0.02 s over 20 process-steps
    (row,) = out["rows"]
    assert abs(row["us_per_step"] - 300.0) < 1e-9  # 0.006 s / 20
    assert abs(row["calls_per_step"] - 2.0) < 1e-9
    assert abs(row["us_per_call"] - 150.0) < 1e-9
