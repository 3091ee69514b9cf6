"""``activesense replay SESSION.mcap``: re-run the fusion center and the robots on a recording.

The recorded hardware traffic (``hw/<id>/sensing``, and ``sim/0/truth`` for the log) is
republished onto Zenoh by :mod:`agents.replay` under a fresh session id, at the recorded pace
or as fast as the processes go, while the normal fusion center, robots and recorder run as in
``activesense run``. Then the new estimates (target
belief, joint posterior, commands) are compared with the recorded ones step by step: the
largest absolute differences are printed and written to DIR/replay_compare.json (per step:
DIR/replay_compare.csv). A replay of an unchanged recording gives differences of 0 (the
algorithms are deterministic and the sensing the same).

The scenario comes from the recording's metadata record ``activesense.scenario`` (key
``json``) or, failing that, from scenario.json beside it.

A recording of several segments (a respawned recorder's ``session.N.mcap``) is read whole; the
replay covers its leading steps that have every hardware message and the recorded estimates to
compare with, so it stops at the first gap (the robots' filters cannot skip a step's odometry).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from activesense.launch_scripts import common, validate
from activesense.launch_scripts.launcher import add_log_level_argument

#: default tolerance of "reproduced" (max abs difference of any estimate)
TOL = 1e-9


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "session",
        help="a recorded session.mcap, or its folder (every segment session.N.mcap is read)",
    )
    parser.add_argument(
        "--pace",
        choices=("recorded", "fast"),
        default="fast",
        help="recorded: the recorded step times; fast: as fast as possible (default)",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="output folder, a new one (default: replay/, replay-2/, ... beside the recording)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="let --out name an existing folder: what a session wrote there is replaced",
    )
    parser.add_argument(
        "--tol", type=float, default=TOL, help=f"reproduced if every difference <= TOL ({TOL})"
    )
    parser.add_argument(
        "--check", action="store_true", help="exit 3 when a difference exceeds --tol"
    )
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        default=None,
        help="join this Zenoh router instead of embedding one",
    )
    parser.add_argument("--lease-ms", type=int, default=None, help="Zenoh transport lease, ms")
    add_log_level_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")


def _watch_progress(path: Path, total: int, quiet: bool, stop: threading.Event) -> None:
    """Draw the player's step count (DIR/replay.progress) as a progress bar until ``stop``."""

    def steps():
        done = 0
        while done < total and not stop.is_set():
            try:
                now = int(path.read_text() or 0)
            except (OSError, ValueError):
                now = done
            while done < now:
                done += 1
                yield done
            stop.wait(0.1)

    for _ in common.progress(steps(), total=total, desc="replay", quiet=quiet):
        pass


def ref_steps(ref) -> int:
    """One past the last step of a recording that has hardware messages."""
    with_hw = [k for k, msgs in ref.hw.items() if any(s.startswith("hw/") for s, _ in msgs)]
    return max(with_hw, default=-1) + 1


def _fmt(v: float) -> float | str:
    return "inf" if v == float("inf") else v


def main(args: argparse.Namespace) -> int:
    from activesense.launch_scripts.launcher import SessionOptions, run_distributed
    from activesense.runtime import scenario as scmod
    from activesense.runtime import sessionfile as sf
    from activesense.runtime.summary import summarize

    path = sf.first_segment(args.session).resolve()
    if not path.is_file():
        print(f"activesense replay: no file {path}", file=sys.stderr)
        return 2
    try:
        scn = sf.load_scenario(path)
        ref = sf.read(path, hardware=True)
        steps = min(scn.steps, ref.hw_steps, ref.estimated_steps or ref.hw_steps)
        if steps < 1 and ref.old_hw:
            raise scmod.ScenarioError(
                "steps",
                f"{path} was recorded by an earlier version (each robot's odometry and "
                "measurements as two messages, hw/<i>/odometry and hw/<i>/measurements); "
                "this version replays hw/<i>/sensing only",
            )
        if steps < 1:
            raise scmod.ScenarioError("steps", f"{path} holds no hardware messages")
        scn = scn.with_overrides(steps=steps)
    except (scmod.ScenarioError, OSError, ValueError) as exc:
        print(f"activesense replay: {exc}", file=sys.stderr)
        return 2
    if steps < ref_steps(ref):  # a gap in the recording (a recorder's death)
        print(
            f"activesense replay: steps 0-{steps - 1} only: the recording lacks messages of "
            f"step {steps} (hardware or estimates)",
            file=sys.stderr,
        )
    recorded = [p.resolve() for p in sf.segments(path)]
    if args.out is not None and (Path(args.out) / "session.mcap").resolve() in recorded:
        print("activesense replay: --out would overwrite the recording", file=sys.stderr)
        return 2
    try:
        out = validate.session_dir(args.out, path.parent, "replay", args.overwrite)
    except validate.FlagError as exc:
        print(f"activesense replay: {exc}", file=sys.stderr)
        return 2
    prog = out / "replay.progress"
    prog.unlink(missing_ok=True)
    scn_path = scmod.save_json(scn, out / "scenario.json")
    stop = threading.Event()
    bar = threading.Thread(
        target=_watch_progress, args=(prog, steps, args.quiet or args.json, stop), daemon=True
    )
    t0 = time.monotonic()
    bar.start()
    try:
        options = SessionOptions(
            connect=args.connect,
            lease_ms=args.lease_ms,
            log_level=args.log_level,
            quiet=args.quiet,
            print_json=args.json,
        )
        rc = run_distributed(
            scn,
            scn_path,
            out,
            options,
            sim=("activesense.agents.replay", ["--recording", str(path), "--pace", args.pace]),
        )
    finally:
        stop.set()
        bar.join(timeout=2.0)
    wall = time.monotonic() - t0
    new_path = out / "session.mcap"
    if rc != 0 or not new_path.exists():
        print(f"activesense replay: the replay session failed (exit {rc})", file=sys.stderr)
        return rc or 1
    new = sf.read(new_path, hardware=False)
    cmp_ = sf.compare(ref, new, steps=range(steps))
    result = {
        "recording": str(path),
        "replay": str(new_path),
        "pace": args.pace,
        "steps": steps,
        "wall_s": round(wall, 3),
        "max_abs": _fmt(cmp_["max_abs"]),
        "max": {q: _fmt(v) for q, v in cmp_["max"].items()},
        "missing": cmp_["missing"],
        "tol": args.tol,
        "reproduced": bool(cmp_["max_abs"] <= args.tol),
    }
    common.write_json(out / "replay_compare.json", result)
    names = list(cmp_["per_step"])
    common.write_csv(
        out / "replay_compare.csv",
        ["step"] + names,
        ([k] + [cmp_["per_step"][q][j] for q in names] for j, k in enumerate(cmp_["steps"])),
    )
    try:
        common.write_json(out / "summary.json", summarize(new_path))
    except Exception as exc:  # noqa: BLE001 - the comparison stands without the summary
        print(f"activesense replay: no summary ({exc})", file=sys.stderr)
    if args.json:
        print(common.dumps_json(result))
    elif not args.quiet:
        rows = [[q, _fmt(v)] for q, v in result["max"].items()]
        rows.append(["all (max abs)", result["max_abs"]])
        common.print_table(["estimate", "max abs difference"], rows)
        verdict = "reproduced" if result["reproduced"] else "DIFFERS"
        print(
            f"\n{verdict} (tol {args.tol:g}) over {steps} steps in {wall:.1f} s; "
            f"wrote {out / 'replay_compare.json'}"
        )
    if args.check and not result["reproduced"]:
        return 3
    return 0
