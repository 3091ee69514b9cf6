"""A warmed-up process that forks a session's processes: they share its memory.

Every process of a session imports the same stack (numpy, scipy, numba's compiled kernels,
zenoh, the roles) and warms up the same library calls. Started one by one, each holds a copy
of all of it: about 90 MB of private memory per robot. Forked from one process that did it
once, they share those pages (copy-on-write) and the kernels' machine code, so that at each
wake-up a process finds more of what it touches already in the machine's caches. Measured on
10 robots at 10 Hz (docs/cpu.md): the robots' proportional memory fell from 905 to 195 MB
in all, and their CPU per step by about a fifth.

The launcher (:func:`activesense.launch_scripts.launcher.spawn_session`) and the transport
floor (``launch_scripts/benches/floor.py``) start one zygote (:class:`Zygote`) and ask it for
each process. Zenoh is imported here but never opened: a fork after Zenoh's threads started
would leave their locks behind in the child. Each child is forked twice, so that it is
re-parented to the launcher, which made itself the children's subreaper
(``PR_SET_CHILD_SUBREAPER``): the launcher waits for its processes and reads their exit
codes as it did with ``subprocess.Popen`` (:class:`Forked`). A child has its own session
(process group), its own environment, stdin from /dev/null and its output in its log, and
runs its module as ``python -m`` would (``runpy``), with the warm-up already done.

``ACTIVESENSE_ZYGOTE=0`` (or a platform without ``fork`` and ``prctl``) spawns each process
with ``subprocess.Popen`` instead, as before.

    ACTIVESENSE_ZYGOTE_PRELOAD=MOD,MOD python -m activesense.runtime.zygote --scenario S.json
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NoReturn

#: set to 0 to spawn every process with subprocess.Popen instead
ENV = "ACTIVESENSE_ZYGOTE"
#: the modules the zygote imports (comma-separated), in its environment
PRELOAD_ENV = "ACTIVESENSE_ZYGOTE_PRELOAD"
#: the warm-up (:func:`activesense.roles.warmup.warm_up`) that the process of each module runs
WARMS = {
    "activesense.agents.robot": "robot",
    "activesense.agents.sim": "sim",
    "activesense.fusion.center": "fusion",
}
_PR_SET_CHILD_SUBREAPER = 36


def enabled() -> bool:
    """Fork the session's processes from a zygote (Linux, not turned off by :data:`ENV`)?"""
    return (
        os.environ.get(ENV, "1") != "0" and sys.platform.startswith("linux") and hasattr(os, "fork")
    )


def _subreaper() -> bool:
    """Make this process the subreaper of its descendants (True when it is)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover
        return False


class Forked:
    """A process forked by a :class:`Zygote`, re-parented to this one: what the launcher uses
    of ``subprocess.Popen`` (``pid``, ``returncode``, :meth:`poll`, :meth:`wait`,
    :meth:`kill`)."""

    def __init__(self, pid: int):
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: gone, its code unknown
                self.returncode = -1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(str(self.pid), timeout or 0.0)
            time.sleep(0.01)
        return self.returncode  # type: ignore[return-value]

    def kill(self) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


class Zygote:
    """The zygote process, started now with the modules ``preload`` imported and the roles'
    library calls warmed up on scenario ``scenario``; :meth:`spawn` forks a process of it.

    Raises RuntimeError when it does not come up (the caller then spawns with Popen)."""

    def __init__(
        self,
        scenario: str | Path,
        preload: Sequence[str],
        env: Mapping[str, str],
        log: str | Path | None = None,
    ):
        if not _subreaper():
            raise RuntimeError("zygote: this process cannot be its children's subreaper")
        err = open(log, "ab") if log is not None else None  # noqa: SIM115 (closed below)
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-P", "-m", "activesense.runtime.zygote",
                 "--scenario", str(scenario), "--room=" + "." * CMDLINE_ROOM],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                # the modules in the environment, not on its command line: a look-up of a
                # process by its module (pgrep -f) finds the process, never the zygote
                env=dict(env, **{PRELOAD_ENV: ",".join(preload)}),
                start_new_session=True,
            )  # fmt: skip
        finally:
            if err is not None:
                err.close()
        ready = self._reply()
        if ready.get("ready") is not True:
            self.close()
            raise RuntimeError(f"zygote: did not start: {ready}")

    def _reply(self) -> dict[str, Any]:
        out = self.proc.stdout
        line = out.readline() if out is not None else b""
        if not line:
            return {"error": f"zygote exited ({self.proc.poll()})"}
        return json.loads(line)

    def spawn(
        self,
        argv: Sequence[str],
        env: Mapping[str, str],
        stdout: str | None,
        stderr: str | None,
        name: str = "",
    ) -> Forked:
        """Fork ``python -m MODULE ARGS`` (``argv``: ``[sys.executable, "-P", "-m", MODULE,
        ARGS...]`` or ``[MODULE, ARGS...]``) with environment ``env``; ``stdout`` and ``stderr``:
        files to append to (None: /dev/null; the same path: one file for both)."""
        args = list(argv)
        if "-m" in args:
            args = args[args.index("-m") + 1 :]
        req = {"argv": args, "env": dict(env), "stdout": stdout, "stderr": stderr, "name": name}
        stdin = self.proc.stdin
        if stdin is None or self.proc.poll() is not None:
            raise RuntimeError("zygote: not running")
        stdin.write((json.dumps(req) + "\n").encode())
        stdin.flush()
        reply = self._reply()
        if "pid" not in reply:
            raise RuntimeError(f"zygote: no process forked: {reply}")
        return Forked(int(reply["pid"]))

    def close(self) -> None:
        if self.proc.poll() is None:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                f.close()


#: the zygote's command line is padded with this many bytes (an argument of its own), so that
#: each child's command line fits where the zygote's was (:func:`_set_cmdline`)
CMDLINE_ROOM = 4096
_PR_SET_NAME, _PR_SET_MM, _PR_SET_MM_ARG_END = 15, 35, 9


def _set_cmdline(argv: Sequence[str], name: str) -> None:
    """Show this forked process as ``argv`` in /proc/PID/cmdline (``ps``, ``pgrep -f``, the
    tests' look-ups: as if it had been started with that command line) and as ``name`` in
    /proc/PID/comm (``top``). The arguments are written over the zygote's own, in the memory
    the kernel reads them from; the rest of it is zeroed and, where the process may
    (CAP_SYS_RESOURCE, rarely granted), the kernel is told where they now end. Else
    ``cmdline`` ends in empty strings (the zeroed room), which ``ps`` and ``pgrep`` do not
    show; a reader that splits it on NUL drops them."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)
        f = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        start, end = int(f[45]), int(f[46])  # arg_start, arg_end (fields 48, 49)
    except (OSError, AttributeError, IndexError, ValueError):  # pragma: no cover
        return
    data = b"\0".join(os.fsencode(a) for a in argv) + b"\0"
    if len(data) > end - start:  # cut to the room there is (ends in a NUL)
        data = data[: end - start - 1] + b"\0"
    ctypes.memmove(start, data, len(data))
    ctypes.memset(start + len(data), 0, end - start - len(data))
    libc.prctl(_PR_SET_MM, _PR_SET_MM_ARG_END, start + len(data), 0, 0)  # may be refused


def start(scenario: str | Path, modules: Sequence[str], log_dir: str | Path) -> Zygote | None:
    """The zygote to fork processes of ``modules`` from, started now (its log in
    ``log_dir``/zygote.log); None when it is off (:func:`enabled`), there is nothing to fork,
    or it does not come up (said on stderr: each process is then spawned on its own)."""
    if not modules or not enabled():
        return None
    env = dict(os.environ, ACTIVESENSE_LAUNCHER_PID=str(os.getpid()))
    try:
        return Zygote(scenario, modules, env, log=Path(log_dir) / "zygote.log")
    except (RuntimeError, OSError) as exc:
        print(f"activesense: {exc}; each process spawned on its own", file=sys.stderr)
        return None


def _open_out(path: str | None) -> int:
    if path is None:
        return os.open(os.devnull, os.O_WRONLY)
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)


def _child(req: dict[str, Any], reply: IO[bytes]) -> NoReturn:
    """In the forked process: become the requested process (never returns: SystemExit with
    its exit code)."""
    import runpy

    code = 1
    try:
        reply.close()  # the zygote's reply pipe (its requests, fd 0, are replaced below)
        os.setsid()
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        out = _open_out(req["stdout"])
        err = out if req["stderr"] == req["stdout"] else _open_out(req["stderr"])
        os.dup2(out, 1)
        os.dup2(err, 2)
        os.environ.clear()
        os.environ.update(req["env"])
        want = req["env"].get("ACTIVESENSE_LAUNCHER_PID")
        deadline = time.monotonic() + 5.0
        while want and os.getppid() != int(want) and time.monotonic() < deadline:
            time.sleep(0.001)  # the intermediate process is exiting: re-parented next
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        sys.argv = list(req["argv"])
        _set_cmdline([sys.executable, "-P", "-m", *sys.argv], req.get("name") or sys.argv[0])
        # run afresh as __main__ (as python -m runs it): the preloaded copy leaves sys.modules,
        # what it imported stays
        sys.modules.pop(sys.argv[0], None)
        try:
            runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:
            c = exc.code
            code = c if isinstance(c, int) else (0 if c is None else 1)
            if not isinstance(c, int) and c is not None:
                print(c, file=sys.stderr)
        except BaseException:  # noqa: BLE001 - printed as the interpreter would
            import traceback

            traceback.print_exc()
            code = 1
    finally:
        # the interpreter's own exit (atexit, buffers flushed), as for a process started on its
        # own: nothing of the zygote's loop runs on, nothing catches it on the way out
        raise SystemExit(code)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="ActiveSense zygote (forks a session's processes)")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--room", default="", help="padding: room for the children's command lines")
    args = ap.parse_args(argv)
    from activesense.runtime.process import die_with_launcher

    die_with_launcher()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops it (stdin closed)
    # the replies on a copy of stdout; stdout itself goes to the log (stderr), so that what an
    # import prints never reaches the launcher as a reply
    sys.stdout.flush()
    reply = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)
    try:
        import importlib

        modules = [m for m in os.environ.pop(PRELOAD_ENV, "").split(",") if m]
        for mod in modules:
            importlib.import_module(mod)
        from activesense.roles.warmup import warm_up
        from activesense.runtime import scenario as scmod

        scn = scmod.load(args.scenario)
        for role in sorted({WARMS[m] for m in modules if m in WARMS}):
            try:  # as the process of the role does at its start (then at no cost)
                warm_up(scn, role)
            except Exception as exc:  # noqa: BLE001 - the process warms up (or fails) itself
                print(f"zygote: warm-up of {role} failed: {exc!r}", file=sys.stderr)
        import gc

        gc.collect()
        gc.freeze()  # the children's collections leave the shared objects alone
    except Exception as exc:  # noqa: BLE001 - told to the launcher, which spawns with Popen
        reply.write((json.dumps({"error": f"{type(exc).__name__}: {exc}"}) + "\n").encode())
        reply.flush()
        return
    reply.write(b'{"ready": true}\n')
    reply.flush()
    requests = sys.stdin.buffer
    for line in requests:
        req = json.loads(line)
        r, w = os.pipe()
        sys.stdout.flush()  # nothing of the zygote's own output left for a child to write
        sys.stderr.flush()
        mid = os.fork()
        if mid == 0:  # the intermediate: fork the child, tell its pid, exit
            os.close(r)
            pid = os.fork()
            if pid == 0:
                os.close(w)
                _child(req, reply)
            os.write(w, str(pid).encode())
            os._exit(0)
        os.close(w)
        got = b""
        while chunk := os.read(r, 64):
            got += chunk
        os.close(r)
        os.waitpid(mid, 0)  # once it is gone, the child is the launcher's (the subreaper)
        out = {"pid": int(got)} if got else {"error": "fork failed"}
        reply.write((json.dumps(out) + "\n").encode())
        reply.flush()


if __name__ == "__main__":
    main()
