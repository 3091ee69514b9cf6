"""The layers import only the layers below them, the library never the application, and the
numerical packages only numpy, scipy, numba and the standard library (docs/architecture.md)."""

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
    out = subprocess.run(
        [sys.executable, "-P", "-c", code], capture_output=True, text=True, check=True
    )
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded == [], f"numerical packages loaded I/O modules: {loaded}"


#: the application's packages (installed as activesense.agents, activesense.fusion,
#: activesense.launch_scripts; the bare names of a checkout too): the library imports none
APPLICATION = ("agents", "fusion", "launch_scripts")


def _is_application(module: str) -> bool:
    parts = module.split(".")
    return parts[0] in APPLICATION or (
        parts[0] == "activesense" and len(parts) > 1 and parts[1] in APPLICATION
    )


def _imported_modules(path):
    """Every module a file imports, at any depth of its code (functions too), with the line;
    relative imports are of the library itself."""
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "activesense":  # from activesense import agents
                for alias in node.names:
                    yield f"activesense.{alias.name}", node.lineno
            else:
                yield node.module, node.lineno
        elif (  # importlib.import_module("activesense.launch_scripts...") / __import__("agents")
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None))
            in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.args[0].value, node.lineno


def test_the_library_imports_no_application_module():
    from pathlib import Path

    lib = Path(__file__).resolve().parents[2] / "activesense"
    files = sorted(lib.rglob("*.py"))
    assert len(files) > 50 and lib / "runtime" / "scenario.py" in files  # every layer is read
    bad = [
        f"{f.relative_to(lib.parent)}:{line} imports {name}"
        for f in files
        for name, line in _imported_modules(f)
        if _is_application(name)
    ]
    assert bad == []


def test_the_import_finder_sees_every_form(tmp_path):
    """The finder above on a file with each form of import (a finder that sees nothing would
    pass the test above)."""
    f = tmp_path / "m.py"
    f.write_text(
        "import agents.robot\n"
        "from activesense.fusion import center\n"
        "def g():\n"
        "    from activesense.launch_scripts.launcher import run_session\n"
        "    import importlib\n"
        "    importlib.import_module('activesense.agents.sim')\n"
        "from . import sibling\n"
        "from activesense import launch_scripts, tracking\n"
        "import numpy as np\n"
    )
    found = sorted((n, line) for n, line in _imported_modules(f) if _is_application(n))
    assert found == [
        ("activesense.agents.sim", 6), ("activesense.fusion", 2),
        ("activesense.launch_scripts", 8), ("activesense.launch_scripts.launcher", 4),
        ("agents.robot", 1),
    ]  # fmt: skip
    assert not _is_application("activesense.tracking") and not _is_application("numpy")


#: the library's layers, bottom up; a layer imports only from the layers below it (and itself)
LAYERS = (
    ("numerics", ("_compile", "_jit", "_poly", "errors", "estimation", "tracking", "formation",
                  "cl", "datasets")),
    ("roles", ("roles",)),
    ("wire", ("runtime", "scenarios")),
    ("experiments", ("experiments",)),
)  # fmt: skip


def _layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "activesense" or len(parts) < 2:
        return None
    for rank, (_, names) in enumerate(LAYERS):
        if parts[1] in names:
            return rank
    return None


def _runtime_imports(path):
    """The imports of a file that run (those under ``if TYPE_CHECKING:`` only name types)."""
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{a.name}" for a in node.names]
            yield (names[0] if node.module == "activesense" else node.module), node.lineno


def test_every_layer_imports_only_the_layers_below():
    """numerics <- roles <- wire (runtime) <- experiments: the numerical packages know nothing
    of a session, the roles nothing of the wire, the wire nothing of the experiments."""
    from pathlib import Path

    lib = Path(__file__).resolve().parents[2] / "activesense"
    bad, seen = [], set()
    for f in sorted(lib.rglob("*.py")):
        own = _layer_of(".".join(f.relative_to(lib.parent).with_suffix("").parts))
        if own is None:
            continue
        seen.add(own)
        for name, line in _runtime_imports(f):
            other = _layer_of(name)
            if other is not None and other > own:
                bad.append(f"{f.relative_to(lib.parent)}:{line} ({LAYERS[own][0]}) imports "
                           f"{name} ({LAYERS[other][0]})")  # fmt: skip
    assert seen == set(range(len(LAYERS)))  # every layer was read
    assert bad == []


def test_the_layer_rule_sees_an_upward_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text(
        "from typing import TYPE_CHECKING\n"
        "from activesense.runtime import messages\n"
        "if TYPE_CHECKING:\n"
        "    from activesense.runtime.scenario import Scenario\n"
        "def g():\n"
        "    from activesense import roles\n"
    )
    found = sorted(_runtime_imports(f))
    assert ("activesense.runtime", 2) in found and ("activesense.roles", 6) in found
    assert all("scenario" not in n for n, _ in found)  # a type-only import does not count
    assert _layer_of("activesense.runtime.bus") > _layer_of("activesense.roles.ring")
    assert _layer_of("activesense.roles.ring") > _layer_of("activesense.cl.qr")
