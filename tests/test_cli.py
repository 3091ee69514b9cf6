import subprocess
import sys

from launch_scripts.cli import BENCHES, EXPERIMENTS, build_parser


def test_help_lists_commands():
    out = subprocess.run(
        [sys.executable, "-m", "launch_scripts.cli", "--help"], capture_output=True, text=True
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

    from launch_scripts import common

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
