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
