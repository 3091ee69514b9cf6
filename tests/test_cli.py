import os
import subprocess
import sys

import pytest

from activesense.launch_scripts.cli import BENCHES, EXPERIMENTS, build_parser


def test_help_lists_commands():
    out = subprocess.run(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", "--help"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0
    for cmd in ("run", "experiment", "bench", "report", "replay"):
        assert cmd in out.stdout


def test_parser_knows_every_experiment_and_bench():
    parser = build_parser()
    for name in EXPERIMENTS:
        assert parser.parse_known_args(["experiment", name])[0].name == name
    for name in BENCHES:
        assert parser.parse_known_args(["bench", name])[0].name == name


def test_the_progress_eta_starts_at_the_first_item(monkeypatch, capsys):
    """A 100 s start-up, then items 1 s apart: the ETA is the items left times 1 s (the
    start-up counted, it was ~ (100 + i) / i s per item)."""
    import re

    from activesense.launch_scripts import common

    clock = {"t": 0.0}
    monkeypatch.setattr(common.time, "monotonic", lambda: clock["t"])

    def items(n):
        clock["t"] += 100.0  # start-up before the first item is done
        for k in range(n):
            yield k
            clock["t"] += 1.0

    total = 10
    for _ in common.progress(items(total), total=total, desc="x"):
        pass
    draws = re.findall(r"(\d+)/10\s+([\d.]+)s eta\s+([\d.]+s|\?)", capsys.readouterr().err)
    by_i = {int(i): eta for i, _, eta in draws}
    assert by_i[1] == "?"
    for i in range(2, total):
        assert float(by_i[i].rstrip("s")) == (total - i) * 1.0, (i, by_i[i])


def test_version_is_the_distribution_s():
    from importlib import metadata

    import activesense

    try:
        want = metadata.version("activesense")
    except metadata.PackageNotFoundError:
        want = activesense.__version__
    out = subprocess.run(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", "--version"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["activesense", want]


def test_every_command_registers_its_own_parser():
    """Each (command, name) has a parser of its own, whose options its module adds when it is
    chosen, and whose ``func`` is then the module's main."""
    import importlib

    from activesense.launch_scripts.cli import COMMANDS, build_commands

    parser, table = build_commands()
    want = {("experiment", n) for n in EXPERIMENTS} | {("bench", n) for n in BENCHES}
    want |= {(c, None) for c in COMMANDS}
    assert set(table) == want
    assert len({id(c.parser) for c in table.values()}) == len(table)
    cmd = table[("report", None)]
    module = cmd.add_arguments()
    assert module is importlib.import_module("activesense.launch_scripts.report")
    args = parser.parse_args(["report", "x.mcap", "--quiet"])
    assert args.func is module.main and args.quiet and args.session == "x.mcap"


@pytest.mark.parametrize(
    "level, code", [("debug", 0), ("Info", 0), ("WARNING", 0), ("error", 0), ("LOUD", 2)]
)
def test_log_level_has_choices_in_any_case(level, code):
    from activesense.launch_scripts.cli import build_commands

    parser, table = build_commands()
    table[("run", None)].add_arguments()
    if code:
        with pytest.raises(SystemExit) as e:
            parser.parse_args(["run", "--log-level", level])
        assert e.value.code == code
    else:
        assert parser.parse_args(["run", "--log-level", level]).log_level == level.upper()


@pytest.mark.parametrize(
    "text, key, value",
    [
        ("robots.count=6", "robots.count", 6),
        ("ring.rtol=1e-4", "ring.rtol", 1e-4),
        ("secure=true", "secure", True),
        ("target.x0=[1, 2.5, 0, 0]", "target.x0", [1, 2.5, 0, 0]),
        ('robots.role="cl"', "robots.role", "cl"),
        ("robots.role=cl", "robots.role", "cl"),  # not a TOML literal: the text
        ("name = my run ", "name", "my run"),
    ],
)
def test_a_set_value_is_a_toml_literal(text, key, value):
    from activesense.launch_scripts.launcher import parse_override

    assert parse_override(text) == (key, value)


@pytest.mark.parametrize("text", ["robots.count", "=3", "robots..count=3", "1robots=3"])
def test_a_set_without_a_dotted_key_is_refused(text):
    from activesense.launch_scripts.launcher import parse_override

    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        parse_override(text)


BAD_OPTIONS = [
    ("steps", 0), ("steps", 2.5), ("steps", True), ("robots", -1), ("seed", -1),
    ("rate", float("nan")), ("rate", -1.0), ("lease_ms", 0), ("live", 70000), ("live", 0),
    ("log_level", "LOUD"), ("log_level", 3), ("session_id", "a/b"), ("connect", "nowhere"),
    ("router_listen", ("tcp/10.0.0.1",)), ("router_connect", "tcp/10.0.0.2:7447"),
    ("only", "sim"), ("overwrite", "yes"), ("out", 3), ("overrides", {"a..b": 1}),
    ("sampler", 3),
]  # fmt: skip


@pytest.mark.parametrize("field, value", BAD_OPTIONS, ids=[f"{f}={v!r}" for f, v in BAD_OPTIONS])
def test_session_options_refuse_a_bad_field_naming_it(field, value):
    from activesense.errors import ActiveSenseError, OptionError
    from activesense.launch_scripts.launcher import SessionOptions

    with pytest.raises(OptionError) as e:
        SessionOptions(**{field: value})
    assert e.value.option == field
    got = e.value.value  # the value, or the one bad item of a tuple
    assert got is value or got == value or (isinstance(value, tuple) and got in value)
    assert isinstance(e.value, ActiveSenseError) and isinstance(e.value, ValueError)


def test_session_options_refuse_conflicting_routers():
    from activesense.errors import OptionError
    from activesense.launch_scripts.launcher import SessionOptions

    ep = "tcp/10.0.0.1:7447"
    for kw, says in [
        (
            {"router_listen": (ep,), "connect": "tcp/127.0.0.1:7447"},
            "--router-listen with --connect",
        ),
        ({"router_connect": (ep,), "secure": True}, "--router-connect with --secure"),
        ({"router_listen": (ep,), "router_connect": (ep,)}, "this router's own --router-listen"),
        ({"secure": True, "connect": "tcp/127.0.0.1:7447"}, "drop --connect"),
    ]:
        with pytest.raises(OptionError, match=says):
            SessionOptions(**kw)


def test_session_options_defaults_and_normal_forms():
    from activesense.launch_scripts.launcher import SessionOptions

    o = SessionOptions(log_level="info", rate=2, only=["sim", "fusion"], overrides={"steps": 3})
    assert (o.log_level, o.rate, o.only, o.overrides) == (
        "INFO",
        2.0,
        ("sim", "fusion"),
        {"steps": 3},
    )
    d = SessionOptions()
    assert (d.steps, d.out, d.overwrite, d.inprocess, d.log_level) == (
        None,
        None,
        False,
        False,
        "WARNING",
    )


def test_run_session_with_an_override_runs_that_many_robots(tmp_path):
    """``robots.count=6`` set before validation: the in-process session's scenario and its
    summary (one localization error per robot it recorded) have 6 robots; the scenario file
    says 3."""
    import json

    from activesense.launch_scripts.launcher import SessionOptions, run_session
    from activesense.runtime import scenario as scmod

    assert scmod.load("default").robots.count == 3
    opts = SessionOptions(
        steps=3, inprocess=True, out=tmp_path / "s", quiet=True, overrides={"robots.count": 6}
    )
    s = run_session("default", opts)
    assert s.exit == 0 and s.mode == "inprocess" and s.out == tmp_path / "s"
    written = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert written == json.loads(json.dumps(s.data))
    assert sorted(written["cl_rmse"]) == [str(i) for i in range(6)] and s.robots == list(range(6))
    assert json.loads((tmp_path / "s" / "scenario.json").read_text())["robots"]["count"] == 6


def test_the_run_command_s_set_changes_the_session(tmp_path):
    import json

    r = subprocess.run(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli",
         "run", "--inprocess", "--steps", "3",
         "--set", "robots.count=6", "--set", "ring.rtol=1e-4", "--out", str(tmp_path / "s"),
         "--json"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert sorted(json.loads(r.stdout)["cl_rmse"]) == [str(i) for i in range(6)]
    scn = json.loads((tmp_path / "s" / "scenario.json").read_text())
    assert scn["robots"]["count"] == 6 and scn["ring"]["rtol"] == 1e-4


def test_blas_threads_are_pinned_once_by_one_function(monkeypatch):
    from activesense.launch_scripts import common

    for var in common.BLAS_THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "4")  # the user's choice
    common.pin_blas_threads(1)
    assert [os.environ[v] for v in common.BLAS_THREAD_VARS] == ["1", "4", "1"]
    common.pin_blas_threads(2, force=True)
    assert [os.environ[v] for v in common.BLAS_THREAD_VARS] == ["2", "2", "2"]
    with pytest.raises(ValueError, match="0"):
        common.pin_blas_threads(0)


def test_blas_pinning_is_written_nowhere_else():
    """No other file of the command line sets a BLAS variable itself."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    hits = [
        str(p.relative_to(root))
        for p in sorted((root / "launch_scripts").rglob("*.py"))
        if '"OPENBLAS_NUM_THREADS"' in p.read_text() and p.name != "common.py"
    ]
    assert hits == []


def test_errors_carry_their_values():
    from activesense.errors import ActiveSenseError, OptionError, ScenarioError
    from activesense.runtime import scenario as scmod

    with pytest.raises(ScenarioError) as e:
        scmod.load("default", {"robots.count": "six"})
    assert (e.value.key, e.value.value) == ("robots.count", "six")
    assert "scenario key 'robots.count'" in str(e.value)
    assert scmod.ScenarioError is ScenarioError and issubclass(ScenarioError, ActiveSenseError)
    err = OptionError("steps", -1, "expected an integer >= 1")
    assert str(err) == "steps -1: expected an integer >= 1" and err.field == "steps"
