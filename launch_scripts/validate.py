"""The command line checked before any work starts: every flag's value and every named file.

:func:`check` runs for ``run``, ``experiment``, ``bench``, ``report`` and ``replay`` alike,
after argparse and before the command: a bad value raises :class:`FlagError` (the flag, its
value, what was expected), which the command line prints and exits 2 on, before any folder is
made or any process starts. The rules go by the flag's name, so that a flag means the same in
every command (``--steps``, ``--seed``, ``--out``, ...), the benchmarks' included:

- counts (``--steps``, ``--trials``, ``--repeats``, ``--lease-ms``, ...) are integers >= 1,
  ``--seed`` an integer >= 0, comma-separated counts (``--sizes``, ``--ns``) likewise,
  ``--bootstrap`` 0 or an integer >= 100;
- every real-valued flag is finite (no NaN, no inf), rates and noise levels > 0 (``--rate``
  >= 0: 0 is "as fast as the processes go"), ``--tol`` and ``--start`` >= 0, ``--gate`` in
  (0, 1);
- ``--connect`` is a Zenoh endpoint ``PROTOCOL/HOST:PORT`` (tcp, udp, tls, quic, ws) or
  ``unixsock-stream/PATH``; ``--live`` a port 1-65535 that is free on 127.0.0.1;
- ``--out`` is a folder that can be made (or, for ``experiment``, ``bench`` and ``report``,
  one that exists); a session's (``run``, ``replay``) must not exist unless ``--overwrite``;
- the recording of ``report`` / ``replay`` is an MCAP file, the ``--dataset`` of ``experiment
  mrclam`` an MR.CLAM folder, a ``--scenario`` option a scenario that loads.

:func:`session_dir` makes a session's folder, exclusively: two launchers started at the same
instant never share one.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import re
import shutil
import socket
import tempfile
from datetime import UTC, datetime
from pathlib import Path

from activesense.errors import OptionError

#: the first bytes of every MCAP file (and its last ones, after the footer)
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: integers >= 1, by argparse destination
COUNTS = frozenset(
    {
        "steps", "robots", "trials", "runs", "repeats", "states", "starts", "priors", "workers",
        "threads", "lease_ms", "big_n", "small_calls", "dense_repeats", "dense_max_k", "max_n",
        "max_standard", "max_suitesparse", "max_lapack", "gbs_cells", "traj_steps", "gbes_max_k",
        "gsr_starts", "realtime_robots", "realtime_steps", "ks", "ms", "followers",
        "max_generic",
    }
)  # fmt: skip
#: integers >= 0
NONNEGATIVE_INTS = frozenset({"seed"})
#: comma-separated integers >= 1
COUNT_LISTS = frozenset({"sizes", "ns"})
#: reals > 0
POSITIVE_REALS = frozenset(
    {
        "dt", "duration", "sigma_v", "sigma_w", "sigma_range", "sigma_bearing", "q", "qs",
        "tolerance", "realtime_rate", "distance", "cell_budget", "train_seconds", "horizon",
        "noise", "p0",
    }
)  # fmt: skip
#: reals >= 0
NONNEGATIVE_REALS = frozenset({"rate", "tol", "start", "rho_sigmas"})
#: reals in (0, 1)
PROBABILITIES = frozenset({"gate"})

#: Zenoh link protocols addressed as HOST:PORT
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_LABEL = r"[A-Za-z0-9]([A-Za-z0-9\-]*[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"{_LABEL}(\.{_LABEL})*")

#: the files of an MR.CLAM dataset folder (robots 1..5)
MRCLAM_FILES = ("Barcodes.dat", "Landmark_Groundtruth.dat") + tuple(
    f"Robot{i}_{kind}.dat"
    for i in range(1, 6)
    for kind in ("Odometry", "Measurement", "Groundtruth")
)

#: what a session writes into its folder: removed before a session reuses it (``--overwrite``)
SESSION_FILES = (
    "session*.mcap", "summary.json", "scenario.json", "membership.json", "process_events.json",
    "replay.progress", "replay_compare.json", "replay_compare.csv",
)  # fmt: skip
SESSION_DIRS = ("logs", "checkpoint", "credentials")


class FlagError(OptionError):
    """A flag's value that the command cannot run with (an
    :class:`activesense.errors.OptionError` named by the flag as typed).

    Parameters
    ----------
    flag : str
        The flag as typed (``--lease-ms``), or the name of a positional argument.
    value : object
        The bad value.
    expected : str
        What was expected instead, or what is wrong with it.
    """

    def __init__(self, flag: str, value, expected: str):
        super().__init__(flag, value, expected)
        self.flag = flag


# --------------------------------------------------------------------------------------------
# One value
# --------------------------------------------------------------------------------------------


def check_count(flag: str, value, lo: int = 1) -> int:
    """``value`` if it is an integer >= ``lo``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise FlagError(flag, value, f"expected an integer >= {lo}")
    return value


def check_real(flag: str, value, lo: float | None = None, strict: bool = False, hi=None) -> float:
    """``value`` if it is a finite real, >= ``lo`` (> with ``strict``), < ``hi``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FlagError(flag, value, "expected a number") from None
    if not math.isfinite(v):
        raise FlagError(flag, value, "expected a finite number")
    if lo is not None and (v < lo or (strict and v == lo)):
        raise FlagError(flag, value, f"expected a number {'>' if strict else '>='} {lo:g}")
    if hi is not None and v >= hi:
        raise FlagError(flag, value, f"expected a number < {hi:g}")
    return v


def check_count_list(flag: str, text) -> list[int]:
    """``"3,10,20"`` -> [3, 10, 20], every one an integer >= 1."""
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts:
        raise FlagError(flag, text, "expected comma-separated integers >= 1")
    out = []
    for p in parts:
        try:
            out.append(check_count(flag, int(p)))
        except (ValueError, FlagError):
            raise FlagError(flag, text, f"{p!r} is not an integer >= 1") from None
    return out


def check_names(flag: str, text, allowed) -> list[str]:
    """A comma-separated subset of ``allowed``, not empty."""
    names = [p.strip() for p in str(text).split(",") if p.strip()]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise FlagError(flag, text, f"expected a comma-separated subset of {','.join(allowed)}")
    return names


def names_type(allowed):
    """An argparse ``type`` for a comma-separated subset of ``allowed`` (kept as the text)."""

    def parse(text: str) -> str:
        try:
            check_names("", text, allowed)
        except FlagError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {exc.expected}") from None
        return text

    parse.__name__ = "names"
    return parse


def check_endpoint(flag: str, text) -> str:
    """A Zenoh endpoint: ``PROTOCOL/HOST:PORT[?metadata][#config]`` or ``unixsock-stream/PATH``."""
    form = "expected PROTOCOL/HOST:PORT (e.g. tcp/127.0.0.1:7447; tcp, udp, tls, quic, ws)"
    locator = re.split(r"[?#]", str(text), maxsplit=1)[0]
    proto, sep, addr = locator.partition("/")
    if not sep or not addr:
        raise FlagError(flag, text, form)
    if proto == "unixsock-stream":
        return text
    if proto not in IP_PROTOCOLS:
        raise FlagError(flag, text, f"unknown protocol {proto!r}: {form}")
    host, sep, port = addr.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit():
        raise FlagError(flag, text, form)
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not _HOSTNAME.fullmatch(host):
            raise FlagError(
                flag, text, f"{host!r} is neither an IP address nor a host name"
            ) from None
    if not 1 <= int(port) <= 65535:
        raise FlagError(flag, text, f"port {port} out of range 1-65535")
    return text


def check_free_port(flag: str, port, host: str = "127.0.0.1") -> int:
    """``port`` if it is 1-65535 and nothing listens on ``host``:``port`` now."""
    check_count(flag, port)
    if port > 65535:
        raise FlagError(flag, port, "expected a port 1-65535")
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a server binds it
        s.bind((host, port))
    except OSError as exc:
        raise FlagError(flag, port, f"{host}:{port} cannot be served ({exc.strerror})") from None
    finally:
        s.close()
    return port


def check_mcap(flag: str, path) -> Path:
    """``path`` if it is a readable file that starts as an MCAP file does, or a session folder
    whose first segment (``session.mcap``) is one."""
    p = Path(path)
    if p.is_dir() and (p / "session.mcap").is_file():
        check_mcap(flag, p / "session.mcap")
        return p
    if not p.is_file():
        raise FlagError(flag, str(path), "no file there" if not p.exists() else "not a file")
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise FlagError(flag, str(path), f"cannot be read ({exc.strerror})") from None
    if head != MCAP_MAGIC:
        raise FlagError(flag, str(path), "not an MCAP file (it does not start with the MCAP magic)")
    return p


def check_dataset(flag: str, path, roots=(Path("."),)) -> Path:
    """An MR.CLAM folder holding every file of :data:`MRCLAM_FILES` (tried under each of
    ``roots`` when relative); the folder found."""
    p = Path(path).expanduser()
    cands = [p] if p.is_absolute() else [Path(r) / p for r in roots]
    folder = next((c for c in cands if c.is_dir()), None)
    if folder is None:
        raise FlagError(flag, str(path), "no such folder (an MR.CLAM dataset folder)")
    missing = [n for n in MRCLAM_FILES if not (folder / n).is_file()]
    if missing:
        raise FlagError(flag, str(path), f"not an MR.CLAM folder: missing {', '.join(missing)}")
    return folder


def _first_existing(p: Path) -> Path:
    q = p
    while not q.exists() and not q.is_symlink() and q.parent != q:
        q = q.parent
    return q


def check_out(flag: str, path) -> Path:
    """``path`` if it is a folder, or one that can be made: tried by making it (and its missing
    parents) and removing what was made, so that nothing is left either way."""
    p = Path(path).expanduser()
    if p.exists() or p.is_symlink():
        if not p.is_dir():
            raise FlagError(flag, str(path), "exists and is not a folder")
        try:
            fd, probe = tempfile.mkstemp(dir=p, prefix=".activesense-probe-")
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise FlagError(flag, str(path), f"cannot write in it ({exc.strerror})") from None
        return p
    base = _first_existing(p.absolute())
    if not base.is_dir():
        raise FlagError(flag, str(path), f"{base} is a file, not a folder")
    made = []
    try:
        for q in reversed([p.absolute(), *p.absolute().parents]):
            if not q.exists():
                os.mkdir(q)
                made.append(q)
    except OSError as exc:
        raise FlagError(flag, str(path), f"cannot be made ({exc.strerror})") from None
    finally:
        for q in reversed(made):
            try:
                os.rmdir(q)
            except OSError:
                pass
    return p


def check_session_out(flag: str, path, overwrite: bool) -> Path:
    """A session's folder: as :func:`check_out`, and not one that exists unless ``overwrite``."""
    p = Path(path).expanduser()
    if (p.exists() or p.is_symlink()) and p.is_dir() and not overwrite:
        raise FlagError(
            flag, str(path), "exists: a session writes into a folder of its own "
            "(choose another, or pass --overwrite to replace the session in it)",
        )  # fmt: skip
    return check_out(flag, path)


# --------------------------------------------------------------------------------------------
# A whole command line
# --------------------------------------------------------------------------------------------


def command_name(args: argparse.Namespace) -> str:
    """``run``, ``experiment tracking-2``, ``bench cl``, ..."""
    if args.command in ("experiment", "bench"):
        return f"{args.command} {args.name}"
    return args.command


def _flag(action: argparse.Action) -> str:
    longs = [o for o in action.option_strings if o.startswith("--")]
    # a positional's metavar may be a tuple (one name per nargs): argparse's own usage line
    # joins it; here the first name is enough
    metavar = action.metavar[0] if isinstance(action.metavar, tuple) else action.metavar
    return (longs or action.option_strings or [metavar or action.dest])[0]


def _check_value(command: str, action: argparse.Action, flag: str, v, args) -> None:
    dest = action.dest
    if action.type is float or isinstance(v, float):
        check_real(flag, v)
    if dest in COUNTS:
        check_count(flag, v)
    elif dest in NONNEGATIVE_INTS:
        check_count(flag, v, lo=0)
    elif dest in COUNT_LISTS:
        check_count_list(flag, v)
    elif dest in POSITIVE_REALS:
        check_real(flag, v, lo=0.0, strict=True)
    elif dest in NONNEGATIVE_REALS:
        check_real(flag, v, lo=0.0)
    elif dest in PROBABILITIES:
        check_real(flag, v, lo=0.0, strict=True, hi=1.0)
    elif dest == "bootstrap":  # resamples: none, or enough for a 95 % percentile interval
        check_count(flag, v, lo=0)
        if 0 < v < 100:
            raise FlagError(flag, v, "expected 0 (no intervals) or an integer >= 100")
    elif dest == "connect":
        check_endpoint(flag, v)
    elif dest == "live":
        check_free_port(flag, v)
    elif dest == "out":
        if command in ("run", "replay"):
            check_session_out(flag, v, bool(getattr(args, "overwrite", False)))
        else:
            check_out(flag, v)
    elif dest == "session" and not action.option_strings:  # the recording of report/replay
        check_mcap(flag, v)
    elif dest == "dataset":
        if command == "run":  # as the launcher finds it: from here, or beside the checkout
            check_dataset(flag, v, roots=(Path("."), Path(__file__).resolve().parents[1]))
        else:
            check_dataset(flag, v)
    elif dest == "scenario" and action.option_strings:  # a run's positional: the launcher's
        from activesense.runtime import scenario as scmod

        try:
            scmod.load(v)
        except scmod.ScenarioError as exc:
            raise FlagError(flag, v, str(exc)) from None


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that keeps the actions of the flags added to it (``flags``, in their
    order, help excepted; those of its argument groups too), for :func:`check` to go through
    without argparse's private ``_actions``. Its subparsers are of this class too."""

    def __init__(self, *args, **kwargs):
        self.flags: list[argparse.Action] = []
        super().__init__(*args, **kwargs)

    def _keep(self, action: argparse.Action) -> argparse.Action:
        if action.dest != "help":
            self.flags.append(action)
        return action

    def add_argument(self, *args, **kwargs) -> argparse.Action:
        return self._keep(super().add_argument(*args, **kwargs))

    def _kept(self, group):
        add = group.add_argument
        group.add_argument = lambda *a, **k: self._keep(add(*a, **k))
        return group

    def add_argument_group(self, *args, **kwargs):
        return self._kept(super().add_argument_group(*args, **kwargs))

    def add_mutually_exclusive_group(self, **kwargs):
        return self._kept(super().add_mutually_exclusive_group(**kwargs))


def check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Check every flag of ``args`` (parsed by ``parser``, the command's own parser, a
    :class:`Parser`) by the rules of this module; FlagError on the first bad one."""
    if not isinstance(parser, Parser):  # a parser that did not keep its flags checks nothing
        raise TypeError(f"validate.check needs a validate.Parser, got {type(parser).__name__}")
    command = command_name(args)
    for action in parser.flags:  # the parser's own flags, in their order
        value = getattr(args, action.dest, None)
        if value is None or isinstance(value, bool):
            continue
        flag = _flag(action)
        for v in value if isinstance(value, list | tuple) else [value]:
            _check_value(command, action, flag, v, args)
    if getattr(args, "secure", False) and getattr(args, "connect", None) and command == "run":
        raise FlagError(
            "--connect", args.connect, "--secure embeds its own router (the session's CA and "
            "access-control policy, which another router does not know): drop --connect",
        )  # fmt: skip


# --------------------------------------------------------------------------------------------
# A session's folder
# --------------------------------------------------------------------------------------------


def _clear_session(p: Path) -> None:
    """Remove what an earlier session wrote into ``p`` (nothing else): its checkpoint, logs,
    credentials, recording and summaries, so that none is taken for this session's."""
    for pattern in SESSION_FILES:
        for f in p.glob(pattern):
            if f.is_file() or f.is_symlink():
                f.unlink()
    for name in SESSION_DIRS:
        d = p / name
        if d.is_dir() and not d.is_symlink():
            shutil.rmtree(d)
        elif d.exists() or d.is_symlink():
            d.unlink()


def session_dir(out, default_parent, stem: str, overwrite: bool = False, flag="--out") -> Path:
    """Make the folder of one session, exclusively (``os.mkdir``: the folder this call made,
    never one another launcher made at the same instant).

    Parameters
    ----------
    out : str or Path or None
        The folder asked for (``--out``); it must not exist, unless ``overwrite`` (then what a
        session wrote into it is removed first).
    default_parent : str or Path
        Without ``out``: the folder is ``default_parent/stem`` (made with its parents), or
        ``stem-2``, ``stem-3``, ... if that exists.
    stem : str
        Name of the default folder.

    Raises
    ------
    FlagError
        ``out`` exists (without ``overwrite``), is a file, or cannot be made.
    """
    if out is None:
        parent = Path(default_parent)
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FlagError(flag, str(parent), f"cannot be made ({exc.strerror})") from None
        n = 1
        while True:
            p = parent / (stem if n == 1 else f"{stem}-{n}")
            try:
                os.mkdir(p)
                return p
            except FileExistsError:
                n += 1
            except OSError as exc:
                raise FlagError(flag, str(p), f"cannot be made ({exc.strerror})") from None
    p = Path(out).expanduser()
    if p.exists() or p.is_symlink():
        check_session_out(flag, p, overwrite)  # a folder we may write in, with overwrite
        _clear_session(p)
        return p
    base = _first_existing(p.absolute())
    if not base.is_dir():
        raise FlagError(flag, str(out), f"{base} is a file, not a folder")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        os.mkdir(p)  # exclusive: fails if another launcher made it since the check
    except FileExistsError:
        raise FlagError(flag, str(out), "was made by another process meanwhile") from None
    except OSError as exc:
        raise FlagError(flag, str(out), f"cannot be made ({exc.strerror})") from None
    return p


def stamp() -> str:
    """UTC time of now for folder names: 20250101-120000."""
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
