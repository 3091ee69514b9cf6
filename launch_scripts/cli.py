"""The ``activesense`` command: run, experiment, bench, report, replay.

Each experiment and benchmark lives in a module of its own under ``launch_scripts/experiments``
or ``launch_scripts/benches`` with two functions::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def main(args: argparse.Namespace) -> int: ...

and is named in the tables below. Every command registers its own parser (``add_parser``, with
``set_defaults(func=...)``); modules are imported only when their command is chosen, so a
missing optional dependency of one never breaks another: a first parse finds the command, whose
module then adds its own options to its parser, and a second parse reads them.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import sys
from dataclasses import dataclass

#: experiment name -> module under launch_scripts.experiments
EXPERIMENTS = {
    "tracking-2": "tracking",
    "tracking-3": "tracking",
    "pioneer": "pioneer",
    "formation": "formation",
    "formation-team": "formation_team",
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


def version() -> str:
    """The installed distribution's version, or the package's own (a checkout not installed)."""
    from importlib import metadata

    try:
        return metadata.version("activesense")
    except metadata.PackageNotFoundError:
        import activesense

        return activesense.__version__


@dataclass(frozen=True)
class Command:
    """One command's parser and the module that implements it (imported when chosen).

    Attributes
    ----------
    parser : argparse.ArgumentParser
        The command's own parser (``activesense bench cl``'s, ...).
    module : str
        Its module, ``launch_scripts.<module>``.
    """

    parser: argparse.ArgumentParser
    module: str

    def load(self):
        """The command's module (ModuleNotFoundError if this build lacks it)."""
        return importlib.import_module(f"activesense.launch_scripts.{self.module}")

    def add_arguments(self):
        """Load the module, let it add its options to the parser; the module."""
        module = self.load()
        module.add_arguments(self.parser)
        self.parser.set_defaults(func=module.main)
        return module


def _not_loaded(args: argparse.Namespace) -> int:  # pragma: no cover - main always loads
    raise RuntimeError("the command's module was not loaded (use launch_scripts.cli.main)")


def _register(sub, name: str, module: str, help: str, table: dict, key) -> None:
    p = sub.add_parser(name, help=help)
    p.set_defaults(func=_not_loaded)
    table[key] = Command(p, module)


def build_commands() -> tuple[argparse.ArgumentParser, dict[tuple[str, str | None], Command]]:
    """The top-level parser and every command by (command, name) (name None for ``run``,
    ``report``, ``replay``), their modules' options not added yet."""
    from activesense.launch_scripts.validate import Parser

    parser = Parser(
        prog="activesense",
        description="Active sensing with teams of mobile robots (distributed Zenoh runtime).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    table: dict[tuple[str, str | None], Command] = {}

    exp = sub.add_parser("experiment", help="reproduce a result of the dissertation")
    exp_sub = exp.add_subparsers(dest="name", required=True, metavar="NAME")
    for name, module in EXPERIMENTS.items():
        _register(exp_sub, name, f"experiments.{module}", f"experiment {name}", table,
                  ("experiment", name))  # fmt: skip

    bench = sub.add_parser("bench", help="speed benchmarks, with ratios against baselines")
    bench_sub = bench.add_subparsers(dest="name", required=True, metavar="NAME")
    for name, module in BENCHES.items():
        _register(bench_sub, name, f"benches.{module}", f"benchmark {name}", table,
                  ("bench", name))  # fmt: skip

    for name, module in COMMANDS.items():
        _register(sub, name, module, name, table, (name, None))
        table[(name, None)].parser.set_defaults(name=name)
    return parser, table


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser (the commands' own options are added once one is chosen)."""
    return build_commands()[0]


def _chosen(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """The first parse: which command. --help is held back from it so that the command's help
    lists its module's options too."""
    first = [a for a in argv if a not in ("-h", "--help")]
    if len(first) == len(argv) or not first:
        return parser.parse_known_args(argv)[0]
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            return parser.parse_known_args(first)[0]
    except SystemExit:
        return parser.parse_known_args(argv)[0]


def main(argv: list[str] | None = None) -> int:
    from activesense.launch_scripts.common import pin_blas_threads

    pin_blas_threads(1)  # before numpy loads: see its docstring
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, table = build_commands()
    known = _chosen(parser, argv)
    key = (known.command, known.name if known.command in ("experiment", "bench") else None)
    command = table[key]
    try:
        command.add_arguments()
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("activesense.launch_scripts"):
            print(f"activesense: '{known.name}' is not available in this build", file=sys.stderr)
            return 2
        raise
    args = parser.parse_args(argv)
    from activesense.errors import ActiveSenseError
    from activesense.launch_scripts import validate

    try:  # every flag and file, before any folder is made or any process starts
        validate.check(command.parser, args)
    except ActiveSenseError as exc:
        print(f"activesense {validate.command_name(args)}: {exc}", file=sys.stderr)
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
