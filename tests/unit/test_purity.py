"""The numerical packages import only numpy, scipy and the standard library (ARCHITECTURE.md)."""

import json
import subprocess
import sys

NUMERICAL = [
    "activesense.estimation",
    "activesense.tracking",
    "activesense.formation",
    "activesense.cl",
]
FORBIDDEN = ["zenoh", "msgpack", "mcap", "matplotlib", "logging.config"]


def test_numerical_packages_load_no_io_modules():
    code = (
        "import importlib, json, pkgutil, sys\n"
        f"for name in {NUMERICAL!r}:\n"
        "    pkg = importlib.import_module(name)\n"
        "    for info in pkgutil.walk_packages(pkg.__path__, name + '.'):\n"
        "        importlib.import_module(info.name)\n"
        f"bad = {FORBIDDEN!r}\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in bad or m in bad)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded == [], f"numerical packages loaded I/O modules: {loaded}"


#: the application's packages: the library (activesense/**) imports none of them
APPLICATION = ("agents", "fusion", "launch_scripts")


def _imported_roots(path):
    """Every top-level package a file imports, at any depth of its code (functions too), with
    the line; relative imports are of the library itself."""
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0], node.lineno
        elif (  # importlib.import_module("launch_scripts...") / __import__("agents")
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None))
            in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.args[0].value.split(".")[0], node.lineno


def test_the_library_imports_no_application_module():
    from pathlib import Path

    lib = Path(__file__).resolve().parents[2] / "activesense"
    files = sorted(lib.rglob("*.py"))
    assert len(files) > 50 and lib / "runtime" / "scenario.py" in files  # every layer is read
    bad = [
        f"{f.relative_to(lib.parent)}:{line} imports {root}"
        for f in files
        for root, line in _imported_roots(f)
        if root in APPLICATION
    ]
    assert bad == []


def test_the_import_finder_sees_every_form(tmp_path):
    """The finder above on a file with each form of import (a finder that sees nothing would
    pass the test above)."""
    f = tmp_path / "m.py"
    f.write_text(
        "import agents.robot\n"
        "from fusion import center\n"
        "def g():\n"
        "    from launch_scripts.launcher import run_session\n"
        "    import importlib\n"
        "    importlib.import_module('agents.sim')\n"
        "from . import sibling\n"
        "import numpy as np\n"
    )
    found = sorted(_imported_roots(f))
    assert found == [
        ("agents", 1), ("agents", 6), ("fusion", 2), ("importlib", 5), ("launch_scripts", 4),
        ("numpy", 8),
    ]  # fmt: skip
