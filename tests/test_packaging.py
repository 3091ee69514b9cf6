"""What `pip install .` installs: everything under the activesense namespace, nothing else at
the top of site-packages (no generic `agents` / `fusion` / `launch_scripts` to collide with
other distributions), with the package data the code reads (scenarios, schemas, py.typed)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    src = tmp_path_factory.mktemp("src") / "activesense"  # a copy: the build writes beside it
    shutil.copytree(
        ROOT, src, ignore=shutil.ignore_patterns(
            ".git", "build", "*.egg-info", "sessions", "results", "__pycache__", ".*cache"
        ),
    )  # fmt: skip
    subprocess.run(
        [sys.executable, "-P", "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir",
         str(out), str(src)],
        check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    (path,) = out.glob("activesense-*.whl")
    return zipfile.ZipFile(path)


def test_the_wheel_installs_only_activesense_at_the_top(wheel):
    tops = {name.split("/")[0] for name in wheel.namelist()}
    dist = {t for t in tops if t.endswith(".dist-info")}
    assert tops - dist == {"activesense"}, sorted(tops)


def test_the_application_is_under_the_namespace(wheel):
    names = set(wheel.namelist())
    for mod in (
        "activesense/agents/robot.py",
        "activesense/agents/sim.py",
        "activesense/fusion/center.py",
        "activesense/launch_scripts/cli.py",
        "activesense/launch_scripts/benches/runtime.py",
        "activesense/launch_scripts/experiments/multistep.py",
        "activesense/roles/ring.py",
    ):
        assert mod in names, mod
    # every package of the checkout is in the wheel (a new folder left out of pyproject's list
    # would be missing from an installed copy only)
    for top in ("activesense", "agents", "fusion", "launch_scripts"):
        for init in (ROOT / top).glob("**/__init__.py"):
            rel = init.relative_to(ROOT)
            inst = rel if rel.parts[0] == "activesense" else Path("activesense", *rel.parts)
            assert inst.as_posix() in names, f"{rel} is not installed"


def test_the_package_data_is_in_the_wheel(wheel):
    names = set(wheel.namelist())
    scenarios = {Path(n).stem for n in names if n.startswith("activesense/scenarios/")}
    assert {"default", "tracking", "formation", "multistep", "cl", "mrclam"} <= scenarios
    assert "activesense/py.typed" in names
    assert any(n.startswith("activesense/runtime/foxglove_schemas/") for n in names)
    entry = wheel.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "activesense = activesense.launch_scripts.cli:main" in entry


def test_the_wheel_has_the_compiled_modules_where_a_compiler_is(wheel):
    """setup.py builds activesense/runtime/_wire.c and activesense/cl/_ownblock.c where a C
    compiler is (and .ci/run requires it); without one the wheel has the Python and numba
    paths only."""
    import os
    import sysconfig

    cc = shutil.which(os.environ.get("CC", "cc"))
    for stem in ("activesense/runtime/_wire.", "activesense/cl/_ownblock."):
        compiled = [n for n in wheel.namelist() if n.startswith(stem)]
        has_so = any(n.endswith(sysconfig.get_config_var("EXT_SUFFIX")) for n in compiled)
        if cc or os.environ.get("ACTIVESENSE_REQUIRE_WIRE"):
            assert has_so, compiled
        else:
            assert not has_so, compiled
