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
