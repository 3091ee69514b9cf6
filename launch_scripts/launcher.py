"""``activesense run``: one distributed session, every process its own OS process.

Starts the Zenoh router (embedded, 127.0.0.1, free port; router per host: also listening on
``--router-listen`` and linked to the routers of ``--router-connect``) unless ``--connect``
names one, spawns the recorder, the fusion center, one robot process per robot and the sim (in
parallel; the sim waits on their liveliness), watches them, stops them all on Ctrl-C or when
one fails (SIGINT, then SIGTERM, then SIGKILL, each to the child's own process group), and
exits non-zero if any failed. Writes DIR/session.mcap, DIR/summary.json (and DIR/logs/, the
children's stderr) and prints the summary.

``--inprocess`` runs the same scenario through the same library calls in this process (no
Zenoh): the reference a distributed run is held to.

The same as a function, for scripts, benchmarks and tests::

    from activesense.launch_scripts.launcher import SessionOptions, run_session

    summary = run_session("default", SessionOptions(steps=20, inprocess=True, quiet=True,
                                                     overrides={"robots.count": 6}))
    summary.exit, summary.out, summary.data["cl_rmse"]

:class:`SessionOptions` holds the flags as typed, validated fields (OptionError names the
field and its value); :func:`run_session` raises ScenarioError / OptionError before any folder
is made or any process starts, and returns a :class:`Summary`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from activesense.errors import ActiveSenseError, OptionError, ScenarioError
from activesense.launch_scripts import common, validate
from activesense.runtime import zygote

if TYPE_CHECKING:
    from activesense.runtime.scenario import Scenario

# One BLAS thread per process, set before numpy loads (this module is imported before any
# numerical one); the children inherit it.
common.pin_blas_threads(1)

#: seconds between the stop signals SIGINT -> SIGTERM -> SIGKILL
STOP_GRACE = 3.0
#: seconds the other processes have to finish once the sim has ended the session
END_GRACE = 5.0
#: after that grace, a recorder still drawing its deferred visualization is waited for while
#: its file grows (at most this long after the session's end, s), and stopped when it has not
#: grown for RECORDER_STALL_S
RECORDER_FINISH_S, RECORDER_STALL_S = 600.0, 5.0
#: the children's log levels (``--log-level``)
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def add_log_level_argument(parser: argparse.ArgumentParser) -> None:
    """``--log-level``: the children's log level, one of LOG_LEVELS (any case)."""
    parser.add_argument(
        "--log-level",
        type=str.upper,
        choices=LOG_LEVELS,
        default="WARNING",
        help="children's log level",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        default="default",
        help="a TOML file or a shipped scenario of activesense/scenarios (default: default)",
    )
    parser.add_argument("--robots", type=int, default=None, help="number of robots")
    parser.add_argument("--steps", type=int, default=None, help="number of steps")
    parser.add_argument("--seed", type=int, default=None, help="seed of the simulation")
    parser.add_argument(
        "--out",
        default=None,
        help="output folder, a new one (default sessions/NAME-TIME-SESSION)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="let --out name an existing folder: what a session wrote there is replaced",
    )
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        default=None,
        help="join this Zenoh router (e.g. tcp/10.0.0.2:7447) instead of embedding one",
    )
    parser.add_argument(
        "--router-listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="router per host: the embedded router also listens here (repeatable), e.g. "
        "tcp/10.0.0.1:7447, for the routers of the other hosts; this host's processes are "
        "then clients of it on 127.0.0.1",
    )
    parser.add_argument(
        "--router-connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="router per host: the embedded router connects to another host's router there "
        "(repeatable; retried until it answers, and whenever it goes); link every pair of "
        "hosts for the session to outlive the loss of one",
    )
    parser.add_argument(
        "--session",
        dest="session_id",
        default=None,
        metavar="ID",
        help="session id (default: a new one); the same on every host of a multi-host session",
    )
    parser.add_argument(
        "--only",
        default=None,
        metavar="NAMES",
        help="spawn only these processes here (comma-separated: recorder, fusion, sim, "
        "robot/I), the rest run on other hosts with the same --session and --connect",
    )
    parser.add_argument(
        "--skip", default=None, metavar="NAMES", help="spawn all processes but these here"
    )
    parser.add_argument(
        "--inprocess",
        action="store_true",
        help="same scenario, same library calls, one process, no Zenoh",
    )
    parser.add_argument("--dataset", default=None, help="MR.CLAM dataset folder (scenario mrclam)")
    parser.add_argument("--rate", type=float, default=None, help="real-time step rate, Hz")
    parser.add_argument("--lease-ms", type=int, default=None, help="Zenoh transport lease, ms")
    parser.add_argument(
        "--secure",
        action="store_true",
        help="TLS on every link, authenticated processes, access control (default deny)",
    )
    parser.add_argument(
        "--live",
        nargs="?",
        type=int,
        const=8765,
        default=None,
        metavar="PORT",
        help="serve a live Foxglove WebSocket view on 127.0.0.1:PORT (default 8765)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        type=_override_type,
        default=None,
        help="set a scenario key before it is validated (repeatable; the value a TOML "
        "literal), e.g. --set robots.count=6 --set ring.rtol=1e-4",
    )
    add_log_level_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no summary table")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


#: a Zenoh endpoint of --router-listen / --router-connect: PROTO/HOST:PORT (no metadata)
_ENDPOINT = re.compile(
    r"(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.\-]*):(\d{1,5})"
)


_ROUTER_FLAGS = ("router-listen", "router-connect")


def _endpoint_problem(text: str) -> str | None:
    """Why ``text`` is not an endpoint PROTO/HOST:PORT (None if it is one)."""
    match = _ENDPOINT.fullmatch(text)
    if match is None:
        return "not an endpoint PROTO/HOST:PORT (tcp, udp, tls or quic; e.g. tcp/10.0.0.2:7447)"
    host, port = match.group(2), int(match.group(3))
    if re.fullmatch(r"[\d.]+", host):
        parts = host.split(".")
        if len(parts) != 4 or any(not p or int(p) > 255 for p in parts):
            return f"{host!r} is not an IPv4 address"
    if not 1 <= port <= 65535:
        return f"port {port} out of range 1-65535"
    return None


def router_flags_problem(
    router_listen=(), router_connect=(), connect: str | None = None, secure: bool = False
) -> tuple[str, object, str] | None:
    """What is wrong with --router-listen / --router-connect, as (field, value, message), or
    None: each value an endpoint, neither with --connect (no embedded router then) nor
    --secure (its router is of one host), no router connecting to its own listen endpoint."""
    flags = {
        "router-listen": list(router_listen or ()),
        "router-connect": list(router_connect or ()),
    }
    for flag, values in flags.items():
        field = flag.replace("-", "_")
        for value in values:
            problem = _endpoint_problem(str(value))
            if problem:
                return field, value, f"--{flag} {value!r}: {problem}"
        if values and connect:
            return (
                field,
                tuple(values),
                (f"--{flag} with --connect: --connect joins a router instead of embedding one"),
            )
        if values and secure:
            return (
                field,
                tuple(values),
                (f"--{flag} with --secure: a secure session's router is of one host only"),
            )
    own = set(flags["router-connect"]) & set(flags["router-listen"])
    if own:
        first = sorted(own)[0]
        return (
            "router_connect",
            first,
            (f"--router-connect {first!r}: this router's own --router-listen"),
        )
    return None


_SESSION_ID = re.compile(r"[A-Za-z0-9_\-.]+")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def _bad(field: str, value, expected: str):
    raise OptionError(field, value, expected)


def _count(field: str, value, lo: int = 1) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < lo):
        _bad(field, value, f"expected an integer >= {lo}")


@dataclass(frozen=True)
class SessionOptions:
    """How one session runs (``activesense run``'s flags as typed keywords); the scenario is
    :func:`run_session`'s other argument. Every field is checked here (OptionError naming the
    field and its value); what needs the scenario (``only`` and ``skip`` name its processes)
    is checked by :func:`run_session` before anything starts. None: the scenario's own value.

    Attributes
    ----------
    robots : int or None
        Number of robots (``robots.count``), >= 1.
    steps : int or None
        Number of steps, >= 1.
    seed : int or None
        Seed of the simulation, >= 0.
    rate : float or None
        Real-time step rate, Hz (``rate_hz``), finite, >= 0 (0: as fast as the processes go).
    dataset : str or None
        MR.CLAM dataset folder (scenario ``mrclam``).
    overrides : mapping of str to object
        Dotted scenario keys set before the scenario is validated (``--set``):
        ``{"robots.count": 6, "ring.rtol": 1e-4}``; applied before the fields above.
    out : str or Path or None
        The session's folder, a new one (default ``sessions/NAME-TIME-SESSION``).
    overwrite : bool
        Let ``out`` name an existing folder: what a session wrote there is replaced.
    inprocess : bool
        The same scenario through the same library calls in this process, no Zenoh.
    connect : str or None
        Join this Zenoh router (``tcp/10.0.0.2:7447``) instead of embedding one.
    router_listen, router_connect : tuple of str
        Router per host: endpoints the embedded router also listens on / connects to
        (PROTO/HOST:PORT; neither with ``connect`` nor ``secure``).
    session_id : str or None
        Session id (letters, digits, ``_``, ``-``, ``.``); default a new one.
    only, skip : tuple of str
        Spawn only these processes here / all but these (``recorder``, ``fusion``, ``sim``,
        ``robot/I``); the rest run on other hosts with the same ``session_id`` and ``connect``.
    lease_ms : int or None
        Zenoh transport lease, ms, >= 1.
    secure : bool
        TLS on every link, authenticated processes, access control (default deny).
    live : int or None
        Serve a live Foxglove WebSocket view on 127.0.0.1:PORT (1-65535).
    log_level : str
        The children's log level, one of :data:`LOG_LEVELS` (any case; kept upper case).
    quiet : bool
        No progress bar, no summary table.
    print_json : bool
        Print the summary as JSON (instead of the table).
    sampler : callable or None
        ``(router, sid, watcher) -> probe``, called once the processes are spawned, and
        ``probe.close()`` once they have ended (a bench's probe,
        :mod:`launch_scripts.benches.soak`); distributed sessions only.
    """

    robots: int | None = None
    steps: int | None = None
    seed: int | None = None
    rate: float | None = None
    dataset: str | None = None
    overrides: Mapping[str, Any] = field(default_factory=dict)
    out: str | Path | None = None
    overwrite: bool = False
    inprocess: bool = False
    connect: str | None = None
    router_listen: tuple[str, ...] = ()
    router_connect: tuple[str, ...] = ()
    session_id: str | None = None
    only: tuple[str, ...] = ()
    skip: tuple[str, ...] = ()
    lease_ms: int | None = None
    secure: bool = False
    live: int | None = None
    log_level: str = "WARNING"
    quiet: bool = False
    print_json: bool = False
    sampler: Callable | None = None

    def __post_init__(self) -> None:
        _count("robots", self.robots)
        _count("steps", self.steps)
        _count("seed", self.seed, lo=0)
        _count("lease_ms", self.lease_ms)
        if self.rate is not None:
            validate.check_real("rate", self.rate, lo=0.0)
            object.__setattr__(self, "rate", float(self.rate))
        for name in ("overwrite", "inprocess", "secure", "quiet", "print_json"):
            if not isinstance(getattr(self, name), bool):
                _bad(name, getattr(self, name), "expected True or False")
        if not isinstance(self.overrides, Mapping) or not all(
            isinstance(k, str) and _KEY.fullmatch(k) for k in self.overrides
        ):
            _bad("overrides", self.overrides, "expected a mapping of dotted keys to values")
        object.__setattr__(self, "overrides", dict(self.overrides))
        if self.out is not None and not isinstance(self.out, str | Path):
            _bad("out", self.out, "expected a folder (str or Path)")
        if self.dataset is not None and not isinstance(self.dataset, str | Path):
            _bad("dataset", self.dataset, "expected a folder (str or Path)")
        if self.connect is not None:
            try:
                validate.check_endpoint("connect", self.connect)
            except validate.FlagError as exc:
                _bad("connect", self.connect, exc.expected)
            if self.secure:
                _bad("connect", self.connect, "--secure embeds its own router (the session's "
                     "CA and access-control policy, which another router does not know): drop "
                     "--connect")  # fmt: skip
        for name in ("router_listen", "router_connect", "only", "skip"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                _bad(name, value, "expected a tuple of strings")
            object.__setattr__(self, name, tuple(value))
        problem = router_flags_problem(
            self.router_listen, self.router_connect, self.connect, self.secure
        )
        if problem:
            raise OptionError(problem[0], problem[1], problem[2], message=problem[2])
        if self.session_id is not None and not (
            isinstance(self.session_id, str) and _SESSION_ID.fullmatch(self.session_id)
        ):
            _bad("session_id", self.session_id, "letters, digits, '_', '-', '.' only")
        if self.live is not None:
            _count("live", self.live)
            if self.live > 65535:
                _bad("live", self.live, "expected a port 1-65535")
        level = self.log_level.upper() if isinstance(self.log_level, str) else self.log_level
        if level not in LOG_LEVELS:
            _bad("log_level", self.log_level, f"expected one of {', '.join(LOG_LEVELS)}")
        object.__setattr__(self, "log_level", level)
        if self.sampler is not None and not callable(self.sampler):
            _bad("sampler", self.sampler, "expected a callable (router, sid, watcher) -> probe")


@dataclass(frozen=True)
class Summary:
    """What :func:`run_session` returns: how the session ended and what it measured.

    Attributes
    ----------
    exit : int
        The session's exit code, as ``activesense run``'s: 0 (done), 1 (a process failed, or
        no summary could be made), 2 (the processes could not start: a secure scenario with
        ``connect``), 130 (interrupted).
    out : Path
        The session's folder (session.mcap, summary.json, scenario.json, logs/).
    scenario : Scenario
        The resolved scenario the processes ran (DIR/scenario.json).
    mode : str
        ``inprocess`` or ``distributed``.
    data : dict
        The summary written to DIR/summary.json (:func:`activesense.runtime.summary.
        summarize`, with ``mode``; ``exit`` and ``started_ns`` for a distributed session);
        empty when the session left no recording to summarize.
    """

    exit: int
    out: Path
    scenario: Any
    mode: str
    data: dict = field(default_factory=dict)

    @property
    def steps(self) -> int | None:
        """Steps recorded (with a posterior)."""
        return self.data.get("steps")

    @property
    def robots(self) -> list[int]:
        """The ids of the robots the summary has a localization error of."""
        return sorted(int(i) for i in self.data.get("cl_rmse", {}))


def parse_override(text: str) -> tuple[str, Any]:
    """``"robots.count=6"`` -> ("robots.count", 6): the value a TOML literal (``6``, ``1e-4``,
    ``true``, ``[1.0, 2.0]``, ``"cl"``), or, when it is none, the text itself (``role=cl``).
    ValueError without a ``KEY=`` or with a key that is not dotted names."""
    import tomllib

    key, sep, raw = str(text).partition("=")
    key = key.strip()
    if not sep or not _KEY.fullmatch(key):
        raise ValueError(f"{text!r}: expected KEY=VALUE (e.g. robots.count=6)")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def _override_type(text: str) -> tuple[str, Any]:
    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _dataset_dir(path: str) -> str:
    """A dataset folder, absolute (relative ones: from here, or beside the checkout)."""
    p = Path(path).expanduser()
    for cand in (p, Path(__file__).resolve().parents[1] / p):
        if cand.is_dir():
            return str(cand.resolve())
    return str(p)


def with_recording(scn):
    """A replay scenario with what every process needs from its dataset: its folder made
    absolute, its description naming the dataset (its folder name), the robots' initial poses
    (the ground truth at the first step, where the filters start), the landmark map, and the
    noise model of ``activesense experiment mrclam``: fitted on the dataset's first
    ``TRAIN_S`` seconds at the scenario's step by the same procedure
    (:func:`activesense.experiments.mrclam.fitted_config`, pooled; the landmark noise its own,
    both kinds scaled to a consistent filter on those seconds), with its odometry
    calibration (``odometry_calibration``, applied by the player to the commands it plays),
    so that both give the same estimates on the same data. Loaded once here, not in every
    process."""
    from activesense.datasets import align, dataset_name, load_mrclam
    from activesense.experiments.mrclam import TRAIN_S, fitted_config
    from activesense.roles import sim
    from activesense.runtime import scenario as scmod

    folder = _dataset_dir(scn.dataset)
    print(f"activesense run: fitting the noise of {dataset_name(folder)} on its first "
          f"{TRAIN_S:g} s (filter runs on that part: under a minute)", file=sys.stderr,
          flush=True)  # fmt: skip
    try:
        data = load_mrclam(folder, n_robots=scn.robots.count)
        train = align(data, dt=scn.dt, duration=TRAIN_S)
        span = float(train.times[-1] - train.times[0])
        cfg, fit = fitted_config(train, (0.0, span))
    except (FileNotFoundError, ValueError) as exc:
        raise scmod.ScenarioError("dataset", str(exc)) from None
    scn = scn.with_overrides(
        {
            "dataset": folder,
            "description": f"MR.CLAM {dataset_name(folder)} replayed, {scn.robots.count} "
            "robots (robot i is the dataset's Robot{i+1}), distributed CL with landmarks",
            "robots.sigma_v": cfg.sigma_v,
            "robots.sigma_omega": cfg.sigma_w,
            "robots.pose_sigma0": cfg.init_sigma,
            "cl.sigma_range": cfg.sigma_range,
            "cl.sigma_bearing": cfg.sigma_bearing,
            "cl.landmark_sigma_range": cfg.sigma_range_landmark or 0.0,
            "cl.landmark_sigma_bearing": cfg.sigma_bearing_landmark or 0.0,
            "cl.gate_prob": cfg.gate_prob or 0.0,
            "cl.method": cfg.method,
            "odometry_calibration": fit.calibration.rows() if fit.calibration else [],
        }
    )
    try:
        run = sim.recording_of(scn)
    except (FileNotFoundError, ValueError) as exc:
        raise scmod.ScenarioError("dataset", str(exc)) from None
    if len(run.times) <= scn.steps:
        raise scmod.ScenarioError("steps", f"the dataset covers {len(run.times) - 1} steps")
    import numpy as np

    x0 = run.truth[0]
    if not np.all(np.isfinite(x0)):
        raise scmod.ScenarioError("dataset", "no ground truth of every robot at the first step")
    return scn.with_overrides(
        initial_poses=[list(map(float, p)) for p in x0],
        landmarks=[list(map(float, p)) for p in run.landmarks],
    )


def resolve(scenario, options: SessionOptions):
    """The validated scenario (a name, a path or a :class:`~activesense.runtime.scenario.
    Scenario`) with the options' overrides: ``overrides`` (``--set``) before validation, then
    ``robots``, ``steps``, ``seed``, ``rate``, ``dataset`` (ScenarioError / OptionError on a
    bad one)."""
    from activesense.runtime import scenario as scmod

    try:
        if isinstance(scenario, scmod.Scenario):
            scn = scenario.with_overrides(options.overrides) if options.overrides else scenario
        else:
            scn = scmod.load(scenario, options.overrides)
    except ScenarioError as exc:
        if exc.key not in options.overrides:
            raise
        value = options.overrides[exc.key]  # an override: named with its value
        raise OptionError("overrides", {exc.key: value}, str(exc)) from None
    scn = scn.with_overrides(
        steps=options.steps,
        seed=options.seed,
        robots_count=options.robots,
        rate_hz=options.rate,
        dataset=options.dataset,
    )
    names = {"recorder", "fusion", "sim"} | {f"robot/{i}" for i in scn.robot_ids}
    for name in ("only", "skip"):
        bad = sorted(set(getattr(options, name)) - names)
        if bad:
            raise OptionError(name, ",".join(getattr(options, name)),
                              f"{bad}: not processes of this session")  # fmt: skip
    if scn.secure and _router_links(options):
        raise OptionError(
            "router_listen", options.router_listen, "", "--router-listen/--router-connect with "
            "a secure scenario: its router is of one host only",
        )  # fmt: skip
    return with_recording(scn) if scn.robots.role == "replay" else scn


# --------------------------------------------------------------------------------------------
# Children
# --------------------------------------------------------------------------------------------


class Child:
    """One spawned process, in its own process group, stderr to DIR/logs/NAME.log."""

    def __init__(
        self,
        name: str,
        argv: list[str],
        log_dir: Path,
        env: dict | None = None,
        zyg: zygote.Zygote | None = None,
    ):
        self.name = name
        self.argv = argv
        self.log_path = log_dir / f"{name.replace('/', '_')}.log"
        self._log = open(self.log_path, "ab")
        env = dict(os.environ, ACTIVESENSE_LAUNCHER_PID=str(os.getpid()), **(env or {}))
        self.zygote = zyg  # forks it (shared memory: activesense.runtime.zygote), or None
        forked = None
        if zyg is not None:
            try:
                log = str(self.log_path)
                forked = zyg.spawn(argv, env, log, log, name=name)
            except (RuntimeError, OSError, ValueError) as exc:
                print(f"activesense run: {name}: {exc}; spawned on its own", file=sys.stderr)
                self.zygote = None
        self.proc: subprocess.Popen | zygote.Forked
        if forked is not None:
            self.proc = forked
        else:
            self.proc = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=self._log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # Ctrl-C reaches the launcher only; it stops each group
                env=env,
            )

    def poll(self) -> int | None:
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def reap_group(self) -> None:
        """SIGKILL whatever is left of the child's process group (grandchildren included)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def close(self) -> None:
        self._log.close()

    def tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def stop_all(children: list[Child], grace: float = STOP_GRACE) -> None:
    """SIGINT every live child, then SIGTERM, then SIGKILL; the recorder goes last."""
    order = [c for c in children if c.name != "recorder"] + [
        c for c in children if c.name == "recorder"
    ]
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        for c in order:
            c.signal(sig)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(c.poll() is None for c in order):
            time.sleep(0.02)
        if all(c.poll() is not None for c in order):
            break
    for c in order:
        try:
            c.proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            pass
        c.reap_group()
        c.close()


def spawn_session(
    scn_path: Path,
    sid: str,
    scn,
    endpoint: str,
    out: Path,
    options: SessionOptions,
    sim: tuple[str, list[str]] | None = None,
    credentials: Path | None = None,
) -> list[Child]:
    """Spawn every process of the session. ``sim``: (module, extra argv) of the process that
    stands in for the hardware (default: agents.sim, or agents.mrclam for a replay scenario);
    ``credentials``: the folder of a secure session (its processes are clients of the router,
    which enforces the access control)."""
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    common_argv = [
        "--scenario",
        str(scn_path),
        "--session",
        sid,
        "--connect",
        endpoint,
        "--log-level",
        options.log_level,
        "--out",
        str(out),
    ]
    if options.lease_ms:
        common_argv += ["--lease-ms", str(options.lease_ms)]
    if credentials is not None:
        common_argv += ["--credentials", str(credentials)]
    elif not options.connect and not _router_links(options):
        # our own router, of this host only: direct peer links (activesense.runtime.bus)
        common_argv += ["--mode", "peer"]
    # -P: the processes run the installed activesense, as the launcher does, never a copy in
    # the folder they start from (a checkout's own kernels would compile again in every one)
    py = [sys.executable, "-P", "-m"]
    specs = [("recorder", py + ["activesense.runtime.recorder"] + common_argv)]
    specs.append(("fusion", py + ["activesense.fusion.center"] + common_argv))
    for i in scn.robot_ids:
        specs.append(
            (f"robot/{i}", py + ["activesense.agents.robot"] + common_argv + ["--id", str(i)])
        )
    if sim is None:
        sim = (
            "activesense.agents.mrclam"
            if scn.robots.role == "replay"
            else "activesense.agents.sim",
            [],
        )
    specs.append(("sim", py + [sim[0]] + common_argv + list(sim[1])))
    live = options.live
    envs = {}
    if live:
        from activesense.runtime.recorder import LIVE_ENV

        envs["recorder"] = {LIVE_ENV: f"127.0.0.1:{int(live)}"}
        print(f"activesense run: live view on ws://127.0.0.1:{int(live)} (Foxglove: Open "
              "connection -> Foxglove WebSocket)", file=sys.stderr)  # fmt: skip
    specs = [(n, a) for n, a in specs if _selected(n, options)]
    zyg = zygote.start(scn_path, [a[a.index("-m") + 1] for _, a in specs], logs)
    return [Child(name, argv, logs, envs.get(name), zyg) for name, argv in specs]


def close_zygotes(children: list[Child]) -> None:
    """Stop the zygote(s) the children were forked from (after they have ended)."""
    for z in {id(c.zygote): c.zygote for c in children if c.zygote is not None}.values():
        z.close()


def _router_links(options: SessionOptions) -> tuple[list[str], list[str]] | tuple[()]:
    """(--router-listen, --router-connect) endpoints, or () for a router of this host only."""
    listen, connect = list(options.router_listen), list(options.router_connect)
    return (listen, connect) if listen or connect else ()


def _names(text) -> tuple[str, ...]:
    """``"recorder, robot/1"`` -> ("recorder", "robot/1"); a list or tuple is taken as it is."""
    if isinstance(text, list | tuple):
        return tuple(str(t).strip() for t in text if str(t).strip())
    return tuple(t.strip() for t in str(text or "").split(",") if t.strip())


def _selected(name: str, options: SessionOptions) -> bool:
    """Is process ``name`` spawned on this host (``--only`` / ``--skip``)?"""
    only, skip = options.only, options.skip
    return (not only or name in only) and name not in skip


def _policy(scn: Scenario, name: str) -> str:
    """What a failure of child ``name`` does: ``on-failure`` (respawn it), ``never`` (a robot:
    the session goes on without it) or ``stop`` (the session stops, non-zero), by the
    scenario's ``[respawn]``."""
    if name == "fusion":
        return scn.respawn.fusion
    if name == "recorder":  # a respawned recorder writes the next segment, session.N.mcap
        return scn.respawn.recorder
    if name.startswith("robot/"):
        return scn.respawn.robots
    return "stop"


class Watch:
    """The children of a session and what happened to them (failures, respawns, losses)."""

    def __init__(self, children: list[Child], scn: Scenario, log_dir: Path):
        self.children = children
        self.scn = scn
        self.log_dir = log_dir
        self.restarts: dict[str, int] = {}
        self.events: list[dict] = []
        self.lost: list[Child] = []
        self._mcap_size = (-1, time.monotonic())  # the recorder's file: size, when it changed

    def _event(self, c: Child, what: str, rc=None) -> None:
        e = {"process": c.name, "event": what, "time_ns": time.time_ns()}
        if rc is not None:
            e["exit"] = rc
        self.events.append(e)
        print(f"activesense run: {c.name} {what}" + (f" (exit {rc})" if rc is not None else ""),
              file=sys.stderr)  # fmt: skip

    def _respawn(self, c: Child) -> Child:
        n = self.restarts.get(c.name, 0) + 1
        self.restarts[c.name] = n
        c.close()
        from activesense.runtime.mailbox import RESTARTS_ENV

        new = Child(c.name, c.argv, self.log_dir, {RESTARTS_ENV: str(n)}, c.zygote)
        self.children[self.children.index(c)] = new
        self._event(new, f"respawned ({n})")
        return new

    def _recorder_finishing(self, ended: float) -> bool:
        """Is the recorder still finishing its file (drawing the visualization it deferred,
        :class:`activesense.runtime.mcaplog.SessionLog`)? Yes while the file grows, up to
        RECORDER_FINISH_S after the session's end."""
        if time.monotonic() - ended > RECORDER_FINISH_S:
            return False
        from activesense.runtime.mcaplog import VIZ_SPOOL_SUFFIX
        from activesense.runtime.sessionfile import segments

        # the segment the recorder writes: the last one (a respawned recorder's, session.N.mcap)
        mcap = (segments(self.log_dir.parent) or [self.log_dir.parent / "session.mcap"])[-1]
        if not mcap.with_name(mcap.name + VIZ_SPOOL_SUFFIX).exists():
            return False  # nothing left to draw: it is stuck, not busy
        try:
            size = mcap.stat().st_size
        except OSError:
            return False
        now = time.monotonic()
        if size != self._mcap_size[0]:
            self._mcap_size = (size, now)
        return now - self._mcap_size[1] < RECORDER_STALL_S

    def run(self) -> list[Child]:
        """Until every child has exited (0) or one failed beyond its policy; returns those."""
        max_restarts = self.scn.respawn.max_restarts
        ended = None
        while True:
            for c in list(self.children):
                rc = c.poll()
                if rc in (None, 0) or c in self.lost:
                    continue
                policy = _policy(self.scn, c.name)
                self._event(c, "failed", rc)
                if policy == "on-failure" and self.restarts.get(c.name, 0) < max_restarts:
                    self._respawn(c)
                elif policy == "never" and c.name.startswith("robot/"):
                    self.lost.append(c)
                else:
                    return [c]
            live = [c for c in self.children if c not in self.lost]
            if all(c.poll() == 0 for c in live):
                return list(self.lost)
            sim = next((c for c in live if c.name == "sim"), None)
            if sim is not None and sim.poll() == 0:  # the session is over: a grace to finish
                ended = ended or time.monotonic()
                if time.monotonic() - ended > END_GRACE:
                    late = [c.name for c in live if c.poll() is None]
                    if late == ["recorder"] and self._recorder_finishing(ended):
                        time.sleep(0.05)
                        continue
                    print(f"activesense run: session over; stopping {late}", file=sys.stderr)
                    return list(self.lost)
            time.sleep(0.05)


#: a kernel module that takes longer than this to load is being compiled: say so, s
COMPILE_NOTICE_S = 0.5


def compile_kernels(quiet: bool = False, stream=None) -> list[tuple[str, float, bool]]:
    """Compile (or load from numba's cache) every numba kernel, here, before any process
    starts: each process would otherwise compile the same kernels at the same time (tens of
    seconds on a fresh install, during which a slow robot misses the session's start-up).

    On a warm cache this takes a fraction of a second and prints nothing. When a kernel module
    takes longer than :data:`COMPILE_NOTICE_S` (it is being compiled), a line says which one
    (``[i/n]``) and, when it is done, how long it took; ``quiet`` prints nothing.

    Returns :func:`activesense._compile.ensure_compiled`'s (name, seconds, cold) per module.
    """
    import threading

    from activesense._compile import ensure_compiled

    stream = sys.stderr if stream is None else stream
    state: dict = {"timer": None, "shown": False}

    def notice(name: str, i: int, n: int) -> None:
        if not state["shown"]:
            print("activesense: compiling the numba kernels (first run of this install; "
                  "once, then loaded from the cache)", file=stream, flush=True)  # fmt: skip
            state["shown"] = True
        print(f"activesense:   [{i + 1}/{n}] {name} ...", file=stream, flush=True)

    def progress(name: str, i: int, n: int) -> None:
        if state["timer"] is not None:
            state["timer"].cancel()
        if quiet:
            return
        state["timer"] = threading.Timer(COMPILE_NOTICE_S, notice, (name, i, n))
        state["timer"].daemon = True
        state["timer"].start()

    try:
        done = ensure_compiled(progress)
    finally:
        if state["timer"] is not None:
            state["timer"].cancel()
    if state["shown"]:
        spent = ", ".join(f"{name} {dt:.1f} s" for name, dt, cold in done if cold)
        print(f"activesense: kernels compiled ({spent or 'loaded'})", file=stream, flush=True)
    return done


class StepProgress:
    """A progress bar of the session's steps on stderr, from the sim's truth messages seen by
    the embedded router (nothing without one, or with ``quiet``)."""

    def __init__(self, router, sid: str, total: int, quiet: bool):
        import threading

        self.step = -1
        self.stop = threading.Event()
        self.thread = None
        self.sub = None
        if router is None or quiet or total < 1:
            return
        from activesense.runtime import messages as m
        from activesense.runtime import protocol as pr

        def on_truth(sample) -> None:
            try:
                self.step = max(self.step, m.unpack_header(sample.payload.to_bytes()).step)
            except Exception:  # noqa: BLE001 - the bar only: the session's checks count it
                pass

        self.sub = router.declare_subscriber(pr.k_truth(sid), on_truth)
        self.thread = threading.Thread(target=self._draw, args=(total,), daemon=True)
        self.thread.start()

    def _draw(self, total: int) -> None:
        def steps():
            done = 0
            while done < total and not self.stop.is_set():
                while done < min(self.step, total):
                    done += 1
                    yield done
                self.stop.wait(0.1)

        for _ in common.progress(steps(), total=total, desc="session"):
            pass

    def close(self) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=1.0)
        if self.sub is not None:
            try:
                self.sub.undeclare()
            except Exception:  # noqa: BLE001 - the router may be closing
                pass


#: the session's CPU per step per process (DIR/cpu.json, :func:`cpu_probe`)
CPU_FILE = "cpu.json"
#: steps at the start of a session left out of its CPU per step (start-up, links warming up)
CPU_WARMUP_STEPS = 5


def cpu_probe(router, sid: str, steps: int, watcher: Watch):
    """CPU of every child (and of this process, which hosts the router) between the sim's
    truth of step :data:`CPU_WARMUP_STEPS` and its closing truth (:mod:`activesense.runtime.cpu`);
    None without an embedded router or for a session too short to leave its start-up out."""
    if router is None or steps <= 2 * CPU_WARMUP_STEPS:
        return None
    from activesense.runtime import cpu
    from activesense.runtime import messages as m
    from activesense.runtime import protocol as pr

    def pids() -> dict[str, int]:
        out = {c.name: c.proc.pid for c in watcher.children}
        out["launcher"] = os.getpid()
        return out

    return cpu.CpuProbe(
        router, pr.k_truth(sid), lambda p: m.unpack_header(p).step, pids, CPU_WARMUP_STEPS, steps
    )


def _write_events(out: Path, watcher: Watch) -> None:
    if watcher.events:
        common.write_json(out / "process_events.json", watcher.events)


def run_distributed(scn, scn_path: Path, out: Path, options: SessionOptions, sim=None) -> int:
    """Run the session's processes to their end; ``sim`` as in :func:`spawn_session`.

    ``options.sampler`` (a bench's, :mod:`launch_scripts.benches.soak`): a callable
    ``(router, sid, watcher) -> probe`` called once the children are spawned; ``probe.close()``
    is called when they have ended."""
    from activesense.runtime import bus as busmod
    from activesense.runtime import keys

    sid = options.session_id or keys.new_session_id()
    router = None
    credentials = None
    secure = options.secure or scn.secure
    if secure:  # a CA, certificates and the access-control policy made for this session
        if options.connect:  # another router knows neither this session's CA nor its policy
            print("activesense run: --secure embeds its router: drop --connect", file=sys.stderr)
            return 2
        from activesense.runtime import security

        credentials = security.prepare(out / "credentials", sid, scn)
    lease_ms = options.lease_ms
    if options.connect:
        endpoint = options.connect
    else:
        import zenoh

        if secure:
            cfg, endpoint = busmod.router_config(lease_ms=lease_ms, credentials=credentials)
        elif links := _router_links(options):  # router per host: linked to the other hosts'
            listen, connect = links
            cfg, endpoint = busmod.linked_router_config(listen, connect, lease_ms)
        else:
            cfg, endpoint = busmod.router_config(lease_ms=lease_ms, gossip=True)
        router = zenoh.open(cfg)
    children: list[Child] = []
    interrupted = False

    def on_term(signum, frame):
        raise KeyboardInterrupt

    # explicit: a shell starting `activesense run &` hands it SIGINT ignored
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.signal(signal.SIGTERM, on_term)
    try:
        compile_kernels(quiet=options.quiet or options.print_json)
        bar = StepProgress(router, sid, scn.steps, quiet=options.quiet or options.print_json)
        # the probe listens before the processes start: forked from the zygote, warm, they
        # can be past its first step before a probe made after them would hear it
        watcher = Watch(children, scn, out / "logs")
        probe = cpu_probe(router, sid, scn.steps, watcher)
        children[:] = spawn_session(scn_path, sid, scn, endpoint, out, options, sim, credentials)
        sampler = options.sampler
        sampler = sampler(router, sid, watcher) if sampler is not None else None
        try:
            failed = watcher.run()
        finally:
            bar.close()
            if probe is not None:
                probe.close()
            if sampler is not None:
                sampler.close()
        children = watcher.children
        _write_events(out, watcher)
        if probe is not None and probe.result() is not None:
            common.write_json(out / CPU_FILE, probe.result())
    except KeyboardInterrupt:
        interrupted = True
        failed = []
    finally:
        stop_all(children)
        close_zygotes(children)
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
        if router is not None:
            router.close()
        if credentials is not None:  # every process has ended: no key is needed any more
            from activesense.runtime import security

            security.discard(credentials)
    if interrupted:
        print("activesense run: interrupted, every process stopped", file=sys.stderr)
        return 130
    if failed:
        for c in failed:
            print(
                f"activesense run: {c.name} failed (exit {c.poll()}); last lines of "
                f"{c.log_path}:\n{c.tail()}",
                file=sys.stderr,
            )
        return 1
    return 0


def report(out: Path, options: SessionOptions, extra: dict | None = None) -> dict:
    from activesense.runtime.summary import summarize, table

    summary = summarize(out / "session.mcap")
    summary.update(extra or {})
    for name, key in (("membership.json", "membership"), ("process_events.json", "processes")):
        if (out / name).exists():  # robots that left or joined; failures and respawns
            summary[key] = json.loads((out / name).read_text())
    common.write_json(out / "summary.json", summary)
    if options.print_json:
        print(common.dumps_json(summary))
    elif not options.quiet:
        head, rows = table(summary)
        common.print_table(head, rows)
        print(f"\nwrote {out / 'session.mcap'} and {out / 'summary.json'}")
    return summary


def run_session(scenario="default", options: SessionOptions | None = None) -> Summary:
    """Run one session: ``activesense run`` as a function.

    Parameters
    ----------
    scenario : str or Path or Scenario
        A shipped scenario's name (``default``, ``tracking``, ...), a TOML or JSON file, or a
        :class:`~activesense.runtime.scenario.Scenario`.
    options : SessionOptions, optional
        How to run it (default: ``SessionOptions()``, a distributed session on this host).

    Returns
    -------
    Summary
        The session's exit code, folder, resolved scenario and summary (``summary.json``).

    Raises
    ------
    ScenarioError
        A bad scenario or override (before any folder is made or any process starts).
    OptionError
        Options that cannot run together with this scenario, or an ``out`` folder that exists
        (without ``overwrite``) or cannot be made.
    """
    from activesense.runtime import keys
    from activesense.runtime import scenario as scmod

    options = SessionOptions() if options is None else options
    scn = resolve(scenario, options)
    # the session id chosen here names the default folder: a folder of one session only
    sid = options.session_id or keys.new_session_id()
    options = dataclasses.replace(options, session_id=sid)
    out = validate.session_dir(
        options.out, "sessions", f"{scn.name}-{validate.stamp()}-{sid}", options.overwrite
    )
    scn_path = scmod.save_json(scn, out / "scenario.json")
    if options.inprocess:
        from activesense.runtime import inprocess

        compile_kernels(quiet=options.quiet or options.print_json)
        inprocess.run(scn, out)
        data = report(out, options, {"mode": "inprocess"})
        return Summary(0, out, scn, "inprocess", data)
    started_ns = time.time_ns()
    rc = run_distributed(scn, scn_path, out, options)
    data = {}
    if (out / "session.mcap").exists():
        try:
            extra = {"mode": "distributed", "exit": rc, "started_ns": started_ns}
            if scn.dataset:  # a replayed dataset: named by its folder
                from activesense.datasets import dataset_name

                extra["dataset"] = dataset_name(scn.dataset)
            data = report(out, options, extra)
        except Exception as exc:  # a killed recorder may leave a file without summary
            print(f"activesense run: no summary ({exc})", file=sys.stderr)
            rc = rc or 1
    return Summary(rc, out, scn, "distributed", data)


#: the flag of the command line of each SessionOptions field named otherwise
_FLAGS = {"session_id": "--session", "overrides": "--set", "print_json": "--json"}


def flag_of(field: str) -> str:
    """The ``activesense run`` flag of a :class:`SessionOptions` field (``lease_ms`` ->
    ``--lease-ms``)."""
    return _FLAGS.get(field, "--" + field.replace("_", "-"))


def options_from_args(args: argparse.Namespace) -> SessionOptions:
    """The :class:`SessionOptions` of a parsed ``activesense run`` command line (OptionError
    named by the flag on a bad one)."""
    try:
        return SessionOptions(
            robots=args.robots,
            steps=args.steps,
            seed=args.seed,
            rate=args.rate,
            dataset=args.dataset,
            overrides=dict(args.overrides or ()),
            out=args.out,
            overwrite=args.overwrite,
            inprocess=args.inprocess,
            connect=args.connect,
            router_listen=tuple(args.router_listen or ()),
            router_connect=tuple(args.router_connect or ()),
            session_id=args.session_id,
            only=_names(args.only),
            skip=_names(args.skip),
            lease_ms=args.lease_ms,
            secure=args.secure,
            live=args.live,
            log_level=args.log_level,
            quiet=args.quiet,
            print_json=args.json,
        )
    except OptionError as exc:
        raise as_flag_error(exc) from None


def as_flag_error(exc: OptionError) -> OptionError:
    """An OptionError of a SessionOptions field as the command line names it (its flag)."""
    if exc.option == "overrides" and isinstance(exc.value, Mapping):  # one --set KEY=VALUE
        shown = " ".join(f"{k}={v!r}" for k, v in exc.value.items())
        return OptionError("--set", exc.value, exc.expected, f"--set {shown}: {exc.expected}")
    if exc.message is not None or exc.option.startswith("-"):
        return exc
    return validate.FlagError(flag_of(exc.option), exc.value, exc.expected)


def main(args: argparse.Namespace) -> int:
    try:
        summary = run_session(args.scenario, options_from_args(args))
    except OptionError as exc:
        print(f"activesense run: {as_flag_error(exc)}", file=sys.stderr)
        return 2
    except ActiveSenseError as exc:
        print(f"activesense run: {exc}", file=sys.stderr)
        return 2
    return summary.exit
