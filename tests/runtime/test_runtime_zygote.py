"""The zygote: a process forked from it runs its module as ``python -m`` would (argv, env,
output, exit code), is this process's child (the subreaper), shows its own command line, and
shares the zygote's memory."""

import os
import signal
import sys
import textwrap
import time
from pathlib import Path

import pytest

from activesense.runtime import scenario as sc
from activesense.runtime import zygote

pytestmark = pytest.mark.skipif(not zygote.enabled(), reason="no fork/prctl here")

MODULE = textwrap.dedent(
    """
    import os, sys, time
    if __name__ == "__main__":
        print("argv", sys.argv[1:], flush=True)
        print("env", os.environ.get("ZYG_TEST"), flush=True)
        print("ppid", os.getppid(), flush=True)
        print("loaded", "activesense.roles.fusion" in sys.modules, flush=True)
        print("oops", file=sys.stderr, flush=True)
        if sys.argv[1] == "sleep":
            time.sleep(60)
        sys.exit(int(sys.argv[1]))
    """
)


@pytest.fixture()
def zyg(tmp_path):
    (tmp_path / "zygmod.py").write_text(MODULE)
    (tmp_path / "zygpkg").mkdir()  # a module of a package, preloaded: as the agents are
    (tmp_path / "zygpkg" / "__init__.py").write_text("")
    (tmp_path / "zygpkg" / "mod.py").write_text(MODULE)
    (tmp_path / "noisy.py").write_text("print('an import that prints')\n")  # not a reply
    scn = sc.save_json(sc.Scenario().with_overrides(robots_count=2), tmp_path / "s.json")
    env = dict(os.environ, ACTIVESENSE_LAUNCHER_PID=str(os.getpid()), PYTHONPATH=str(tmp_path))
    z = zygote.Zygote(
        scn, ["noisy", "zygpkg.mod", "activesense.fusion.center"], env, log=tmp_path / "zygote.log"
    )
    yield z, env, tmp_path
    z.close()


def test_a_forked_process_runs_its_module_with_its_argv_env_and_exit_code(zyg):
    z, env, d = zyg
    out, err = d / "out.log", d / "err.log"
    p = z.spawn([sys.executable, "-P", "-m", "zygpkg.mod", "3"], dict(env, ZYG_TEST="yes"),
                str(out), str(err), name="robot/7")  # fmt: skip
    assert p.wait(timeout=30) == 3
    text = out.read_text()
    assert "argv ['3']" in text
    assert "env yes" in text
    assert f"ppid {os.getpid()}" in text  # re-parented to this process, the subreaper
    assert "loaded True" in text  # imported by the zygote (fusion.center), warmed up there
    assert err.read_text().strip() == "oops"  # nothing else: no warning of runpy's either
    assert "an import that prints" not in text  # the zygote's output is not the child's
    p0 = z.spawn(["zygmod", "0"], env, str(out), str(out))
    assert p0.wait(timeout=30) == 0 and p0.poll() == 0


def test_a_forked_process_shows_its_own_command_line_and_can_be_killed(zyg):
    z, env, d = zyg
    p = z.spawn([sys.executable, "-P", "-m", "zygmod", "sleep"], env, None, None, name="robot/7")
    deadline = time.monotonic() + 30
    want = [sys.executable, "-P", "-m", "zygmod", "sleep"]
    while time.monotonic() < deadline:
        cmd = Path(f"/proc/{p.pid}/cmdline").read_bytes().rstrip(b"\0").split(b"\0")
        if [c.decode() for c in cmd] == want:
            break
        time.sleep(0.01)
    else:
        raise AssertionError(f"cmdline {cmd!r}")
    assert Path(f"/proc/{p.pid}/comm").read_text().strip() == "robot/7"
    assert os.getpgid(p.pid) == p.pid  # a session (process group) of its own
    assert p.poll() is None
    os.killpg(p.pid, signal.SIGTERM)
    assert p.wait(timeout=30) == -signal.SIGTERM


def test_forked_processes_share_the_zygotes_memory(zyg):
    """Two forked processes hold less private memory than a process of their own does."""
    z, env, d = zyg
    procs = [z.spawn(["zygmod", "sleep"], env, None, None) for _ in range(2)]
    try:
        time.sleep(1.0)

        def private_kb(pid):
            rows = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
            got = {r.split(":")[0]: int(r.split()[1]) for r in rows if r.endswith("kB")}
            return got["Private_Clean"] + got["Private_Dirty"], got["Rss"]

        for p in procs:
            private, rss = private_kb(p.pid)
            assert private < 0.5 * rss, (private, rss)  # most of it shared
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=30)


def test_it_is_off_with_its_environment_variable(monkeypatch):
    monkeypatch.setenv(zygote.ENV, "0")
    assert not zygote.enabled()
