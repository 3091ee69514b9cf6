"""The ``activesense`` command: run, experiment, bench, report, replay.

Each experiment and benchmark lives in a module of its own under ``launch_scripts/experiments``
or ``launch_scripts/benches`` with two functions::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def main(args: argparse.Namespace) -> int: ...

and is named in the tables below; modules are imported only when their command is chosen, so a
missing optional dependency of one never breaks another.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import sys

#: experiment name -> module under launch_scripts.experiments
EXPERIMENTS = {
    "tracking-2": "tracking",
    "tracking-3": "tracking",
    "formation": "formation",
    "multistep": "multistep",
    "cl-qr": "cl_qr",
    "mrclam": "mrclam",
    "consistency": "consistency",
}

#: benchmark name -> module under launch_scripts.benches
BENCHES = {
    "tracking": "tracking",
    "formation": "formation",
    "multistep": "multistep",
    "cl": "cl",
    "runtime": "runtime",
    "profile": "profile",
    "soak": "soak",
}

#: other subcommands -> module under launch_scripts
COMMANDS = {
    "run": "launcher",
    "report": "report",
    "replay": "replay",
}


def _load(package: str, module: str):
    return importlib.import_module(f"launch_scripts.{package}{module}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="activesense",
        description="Active sensing with teams of mobile robots (distributed Zenoh runtime).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    exp = sub.add_parser("experiment", help="reproduce a result of the dissertation")
    exp_sub = exp.add_subparsers(dest="name", required=True, metavar="NAME")
    for name, module in EXPERIMENTS.items():
        p = exp_sub.add_parser(name, help=f"experiment {name}")
        p.set_defaults(_package="experiments.", _module=module)

    bench = sub.add_parser("bench", help="speed benchmarks, with ratios against baselines")
    bench_sub = bench.add_subparsers(dest="name", required=True, metavar="NAME")
    for name, module in BENCHES.items():
        p = bench_sub.add_parser(name, help=f"benchmark {name}")
        p.set_defaults(_package="benches.", _module=module)

    for name, module in COMMANDS.items():
        p = sub.add_parser(name, help=f"{name}")
        p.set_defaults(_package="", _module=module, name=name)
    return parser


def main(argv: list[str] | None = None) -> int:
    from launch_scripts.common import pin_blas_threads

    pin_blas_threads(1)  # before numpy loads: see its docstring
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    # Two passes: the first finds the chosen command, whose module then adds its own options.
    # --help is held back from the first pass so that it lists the module's options too.
    first = [a for a in argv if a not in ("-h", "--help")]
    if len(first) == len(argv) or not first:
        known, _ = parser.parse_known_args(argv)
    else:
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                known, _ = parser.parse_known_args(first)
        except SystemExit:
            known, _ = parser.parse_known_args(argv)
    try:
        module = _load(known._package, known._module)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("launch_scripts"):
            print(f"activesense: '{known.name}' is not available in this build", file=sys.stderr)
            return 2
        raise
    chosen = parser._subparsers._group_actions[0].choices[known.command]  # noqa: SLF001
    if known.command in ("experiment", "bench"):
        chosen = chosen._subparsers._group_actions[0].choices[known.name]  # noqa: SLF001
    module.add_arguments(chosen)
    args = parser.parse_args(argv)
    from launch_scripts import validate

    try:  # every flag and file, before any folder is made or any process starts
        validate.check(chosen, args)
    except validate.FlagError as exc:
        print(f"activesense {validate.command_name(args)}: {exc}", file=sys.stderr)
        return 2
    return int(module.main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
