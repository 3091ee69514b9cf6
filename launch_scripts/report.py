"""``activesense report SESSION.mcap [-o DIR]``: figures, tables and an HTML page of a session.

SESSION: the recording's first segment or its folder; every segment (``session.mcap``,
``session.1.mcap``, ... of a respawned recorder) is read, and the steps the recording lost
are in the summary table (``recording``).

From the wire channels of the recording (never the visualization channels): the ground truth
(``sim/0/truth``), the fusion center's target belief and joint CL posterior, the statistics.
Writes to DIR (default: report/ beside the recording)

- trajectories.png: true and estimated robots and target, with 3-sigma ellipses;
- covariance.png: trace of the position covariance over time (target, each robot's CL);
- error.png: position error over time (target with its 3 sqrt(tr P) bound, each robot);
- sweeps.png: Gauss-Seidel (GSR) sweeps per step;
- latency.png: histogram of the step latency (the sim's step start to all commands);
- timeseries.csv, sweeps.csv, latency.csv: the numbers behind them; report.json: the
  session summary (:func:`activesense.runtime.summary.summarize`) and the file list;
- index.html: the summary table and the figures.
"""

from __future__ import annotations

import argparse
import html
import sys
from pathlib import Path

import numpy as np

from activesense.launch_scripts import common

#: one colour per robot (cycled), the target's estimate and its truth
ROBOT_COLORS = ("#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2")
TARGET_COLOR = "#d62728"
TRUTH_COLOR = "#222222"
#: 3-sigma ellipses drawn on about this many steps of each trajectory
ELLIPSES = 8
NSIGMA = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "session",
        help="a recorded session.mcap, or its folder (every segment session.N.mcap is read)",
    )
    parser.add_argument(
        "-o", "--out", default=None, help="output folder (default: report/ beside the recording)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    parser.add_argument("--json", action="store_true", help="print report.json")


# --------------------------------------------------------------------------------------------
# The numbers
# --------------------------------------------------------------------------------------------


def series(rec) -> dict:
    """Per-step arrays of a :class:`~activesense.runtime.sessionfile.Recording`.

    Returns ``{"steps": (K,) int, "target": {...} or None, "robots": {id: {...}}}``; each
    entity holds ``true`` (K, 2), ``est`` (K, 2), ``cov`` (K, 2, 2) position covariance,
    ``err`` (K,) position error (m) and ``trace`` (K,) (m^2), NaN where a step lacks one.
    """
    steps = np.array(sorted(set(rec.posterior) | set(rec.belief)), dtype=int)
    K = len(steps)

    def blank():
        return {
            "true": np.full((K, 2), np.nan),
            "est": np.full((K, 2), np.nan),
            "cov": np.full((K, 2, 2), np.nan),
        }

    target = blank() if rec.belief else None
    robots: dict[int, dict] = {}
    for j, k in enumerate(steps):
        tr = rec.truth.get(int(k))
        if target is not None:
            b = rec.belief.get(int(k))
            if b is not None and b.x_post.size >= 2:
                target["est"][j] = b.x_post[:2]
                target["cov"][j] = b.P_post[:2, :2]
            if tr is not None and tr.target.size >= 2:
                target["true"][j] = tr.target[:2]
        post = rec.posterior.get(int(k))
        if post is not None:
            for r, i in enumerate(post.ids):
                e = robots.setdefault(int(i), blank())
                e["est"][j] = post.x[r, :2]
                e["cov"][j] = post.P[3 * r : 3 * r + 2, 3 * r : 3 * r + 2]
        if tr is not None:
            for i, p in zip(tr.ids, tr.poses, strict=True):
                robots.setdefault(int(i), blank())["true"][j] = p[:2]
    for ent in [target, *robots.values()]:
        if ent is None:
            continue
        ent["err"] = np.hypot(*(ent["est"] - ent["true"]).T)
        ent["trace"] = np.trace(ent["cov"], axis1=1, axis2=2)
    return {"steps": steps, "target": target, "robots": dict(sorted(robots.items()))}


def _stats_arrays(rec) -> tuple[np.ndarray, np.ndarray]:
    sim, fus = rec.stats.get("sim/0"), rec.stats.get("fusion/0")
    lat = sim.latency_ns / 1e6 if sim is not None else np.zeros(0)
    sw = fus.sweeps if fus is not None else np.zeros(0, dtype=int)
    return lat, sw


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def _ellipse(ax, mean, cov, color) -> None:
    from matplotlib.patches import Ellipse

    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        return
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    w = np.sqrt(np.clip(w, 0.0, None))
    angle = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
    ax.add_patch(
        Ellipse(
            mean,
            2 * NSIGMA * w[1],
            2 * NSIGMA * w[0],
            angle=angle,
            fill=False,
            color=color,
            lw=1.0,
            alpha=0.8,
        )
    )


def fig_trajectories(plt, s: dict, path: Path) -> Path:
    tracks = [
        e[q] for e in [s["target"], *s["robots"].values()] if e is not None for q in ("true", "est")
    ]
    pts = np.concatenate(tracks) if tracks else np.zeros((0, 2))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    span = np.ptp(pts, axis=0) if len(pts) else np.ones(2)
    aspect = float(np.clip((span[0] + 1.0) / (span[1] + 1.0), 0.6, 1.8))
    fig, ax = plt.subplots(figsize=(6.0 * aspect + 2.8, 6.5))  # room for the legend beside
    K = len(s["steps"])
    marks: np.ndarray | list[int] = (
        np.unique(np.linspace(0, K - 1, min(ELLIPSES, K)).astype(int)) if K else []
    )
    ents = [
        (f"robot {i}", ROBOT_COLORS[n % len(ROBOT_COLORS)], e)
        for n, (i, e) in enumerate(s["robots"].items())
    ]
    if s["target"] is not None:
        ents.append(("target", TARGET_COLOR, s["target"]))
    for name, color, e in ents:
        ax.plot(*e["true"].T, color=color, lw=2.2, alpha=0.35, label=f"{name} true")
        ax.plot(*e["est"].T, color=color, lw=1.2, ls="--", label=f"{name} estimate")
        ok = np.all(np.isfinite(e["true"]), axis=1)
        if ok.any():
            ax.plot(*e["true"][ok][0], "o", color=color, ms=5)
            ax.plot(*e["true"][ok][-1], "s", color=color, ms=5)
        for j in marks:
            _ellipse(ax, e["est"][j], e["cov"][j], color)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Trajectories (solid: true, dashed: estimate; {NSIGMA:g}-sigma ellipses)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    return _save(plt, fig, path)


def _time_axis(s: dict, dt: float | None):
    if dt:
        return s["steps"] * dt, "time (s)"
    return s["steps"], "step"


def _panels(plt, s: dict):
    """One panel for the target (if any) and one for the robots: (fig, target_ax, robots_ax)."""
    if s["target"] is None:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        return fig, None, ax
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
    return fig, ax0, ax1


def _robots_panel(ax, s: dict, t, field: str, title: str, log: bool = False) -> None:
    """Every robot's ``field`` over ``t`` on ``ax`` (log scale with ``log``)."""
    draw = ax.semilogy if log else ax.plot
    for n, (i, e) in enumerate(s["robots"].items()):
        draw(t, e[field], color=ROBOT_COLORS[n % len(ROBOT_COLORS)], label=f"{i}")
    ax.set_title(title)
    ax.legend(title="robot", fontsize=8)


def _finish(fig, xlabel: str, ylabel: str, which: str = "major") -> None:
    for ax in fig.axes:
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which=which)


def fig_covariance(plt, s: dict, path: Path, dt: float | None) -> Path:
    t, xl = _time_axis(s, dt)
    fig, ax_t, ax_r = _panels(plt, s)
    if ax_t is not None:
        ax_t.semilogy(t, s["target"]["trace"], color=TARGET_COLOR, lw=1.5)
        ax_t.set_title("target: trace of the position covariance")
    _robots_panel(ax_r, s, t, "trace", "robots (CL): trace of the position covariance", log=True)
    _finish(fig, xl, "m$^2$", which="both")
    return _save(plt, fig, path)


def fig_error(plt, s: dict, path: Path, dt: float | None) -> Path:
    t, xl = _time_axis(s, dt)
    fig, ax_t, ax_r = _panels(plt, s)
    if ax_t is not None:
        e = s["target"]
        ax_t.plot(t, e["err"], color=TARGET_COLOR, lw=1.5, label="error")
        ax_t.plot(
            t, NSIGMA * np.sqrt(e["trace"]), color=TARGET_COLOR, ls=":", label=r"3$\sqrt{tr P}$"
        )
        ax_t.legend(fontsize=8)
        ax_t.set_title("target: position error")
    _robots_panel(ax_r, s, t, "err", "robots (CL): position error")
    _finish(fig, xl, "m")
    return _save(plt, fig, path)


def fig_sweeps(plt, sweeps: np.ndarray, path: Path, max_sweeps: int | None) -> Path:
    fig, ax = plt.subplots(figsize=(11, 3))
    ax.bar(np.arange(len(sweeps)), sweeps, width=1.0, color="#1f77b4", edgecolor="#12507a")
    if max_sweeps:
        ax.axhline(max_sweeps, color="#555555", ls=":", lw=1, label=f"max_sweeps = {max_sweeps}")
        ax.legend(fontsize=8, loc="lower right")
    ax.set_xlabel("step")
    ax.set_ylabel("sweeps")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(f"Gauss-Seidel (GSR) sweeps per step (mean {np.mean(sweeps):.2f})")
    ax.grid(alpha=0.3, axis="y")
    return _save(plt, fig, path)


def fig_latency(plt, lat_ms: np.ndarray, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7.5, 4))
    ax.hist(lat_ms, bins=min(40, max(5, len(lat_ms) // 3)), color="#2ca02c", edgecolor="#176117")
    med, p99 = np.median(lat_ms), np.percentile(lat_ms, 99)
    ax.axvline(med, color="#222222", ls="--", lw=1, label=f"median {med:.1f} ms")
    ax.axvline(p99, color=TARGET_COLOR, ls=":", lw=1.5, label=f"p99 {p99:.1f} ms")
    ax.set_xlabel("step latency (ms)")
    ax.set_ylabel("steps")
    ax.set_title(f"Step latency ({len(lat_ms)} steps)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def write_tables(out: Path, s: dict, lat_ms, sweeps, dt: float | None) -> list[Path]:
    head = ["step", "t_s"]
    cols = [s["steps"], s["steps"] * dt if dt else np.full(len(s["steps"]), np.nan)]
    ents = ([("target", s["target"])] if s["target"] is not None else []) + [
        (f"robot{i}", e) for i, e in s["robots"].items()
    ]
    for name, e in ents:
        head += [f"{name}_{q}" for q in ("true_x", "true_y", "est_x", "est_y", "err", "trace")]
        cols += [e["true"][:, 0], e["true"][:, 1], e["est"][:, 0], e["est"][:, 1]]
        cols += [e["err"], e["trace"]]
    rows = ([_cell(c[j]) for c in cols] for j in range(len(s["steps"])))
    files = [common.write_csv(out / "timeseries.csv", head, rows)]
    files.append(
        common.write_csv(out / "sweeps.csv", ["step", "sweeps"], enumerate(sweeps.tolist()))
    )
    files.append(
        common.write_csv(out / "latency.csv", ["step", "latency_ms"], enumerate(lat_ms.tolist()))
    )
    return files


def _cell(v):
    v = v.item() if hasattr(v, "item") else v
    return "" if isinstance(v, float) and not np.isfinite(v) else v


# --------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------

CAPTIONS = {
    "trajectories.png": "True (solid) and estimated (dashed) trajectories of the robots and the "
    "target, with the estimates' 3-sigma position ellipses; o start, square end.",
    "covariance.png": "Trace of the position covariance: the target's posterior (fusion center "
    "EKF) and each robot's block of the joint CL posterior.",
    "error.png": "Position error against the ground truth: target (with 3 sqrt(tr P)) and each "
    "robot's CL estimate.",
    "sweeps.png": "Gauss-Seidel ring (Algorithm 2) sweeps per step.",
    "latency.png": "Step latency: the sim's step start to every robot's command.",
}

_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>ActiveSense report: {title}</title>
<style>
body {{ font-family: sans-serif; margin: 24px; color: #222; background: #fff; max-width: 1200px; }}
h1 {{ font-size: 22px; margin-bottom: 4px; }} .sub {{ color: #666; margin-top: 0; }}
.cols {{ display: flex; gap: 24px; align-items: flex-start; flex-wrap: wrap; }}
table {{ border-collapse: collapse; font-size: 13px; }}
td, th {{ border-bottom: 1px solid #ddd; padding: 3px 10px; text-align: left; }}
td.v {{ text-align: right; font-family: monospace; }}
figure {{ margin: 0 0 18px 0; }} figcaption {{ font-size: 12px; color: #555; max-width: 760px; }}
img {{ max-width: 100%; border: 1px solid #eee; }}
</style></head>
<body>
<h1>ActiveSense session report: {title}</h1>
<p class="sub">{sub}</p>
<div class="cols">
<div><h2>Summary</h2><table>
<tr><th>quantity</th><th>value</th></tr>
{rows}
</table>
<h2>Data</h2><ul>{files}</ul></div>
<div>{first}</div>
</div>
{figures}
<script>
// For headless checks: how many figures loaded, and where they are on the page.
window.addEventListener("load", function () {{
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) {{ return i.complete && i.naturalWidth > 0; }});
  document.body.setAttribute("data-images", imgs.length);
  document.body.setAttribute("data-images-loaded", ok.length);
  document.body.setAttribute("data-image-boxes", JSON.stringify(imgs.map(function (i) {{
    var r = i.getBoundingClientRect();
    return [i.getAttribute("src"), r.left + window.scrollX, r.top + window.scrollY,
            r.width, r.height];
  }})));
}});
</script>
</body></html>
"""


def _figure(name: str) -> str:
    cap = html.escape(CAPTIONS.get(name, ""))
    return f'<figure><img src="{name}" alt="{name}"><figcaption>{cap}</figcaption></figure>'


def write_html(out: Path, title: str, sub: str, summary: dict, figs, data_files) -> Path:
    from activesense.runtime.summary import table

    _, rows = table(summary)

    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    trs = "\n".join(
        f'<tr><td>{html.escape(str(q))}</td><td class="v">{html.escape(fmt(v))}</td></tr>'
        for q, v in rows
    )
    names = [p.name for p in figs]
    first = _figure(names[0]) if names else "<p>No figures: the recording holds no estimates.</p>"
    files = "".join(f'<li><a href="{p.name}">{p.name}</a></li>' for p in data_files)
    page = _PAGE.format(
        title=html.escape(title),
        sub=html.escape(sub),
        rows=trs,
        files=files,
        first=first,
        figures="\n".join(_figure(n) for n in names[1:]),
    )
    path = out / "index.html"
    path.write_text(page)
    return path


# --------------------------------------------------------------------------------------------
# Command
# --------------------------------------------------------------------------------------------


def _ranges(steps) -> str:
    """[3, 4, 5, 9] -> '3-5, 9'."""
    out: list[str] = []
    run: list[int] = []
    for k in steps:
        if run and k == run[-1] + 1:
            run.append(k)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}")
        run = [k]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}")
    return ", ".join(out)


def truncation(rec, steps) -> dict | None:
    """What a recording cut short holds and lacks (None for a whole file): ``steps`` (the
    steps with an estimate), ``expected_steps`` (the scenario's), ``missing_steps`` (as
    ranges), ``missing`` (what is not in the file, in words) and ``why``."""
    if not rec.truncated:
        return None
    want = (rec.scenario or {}).get("steps")
    have = {int(k) for k in steps}
    lost = sorted(set(range(int(want))) - have) if isinstance(want, int) else []
    missing = [f"steps {_ranges(lost)}"] if lost else []
    if "sim/0" not in rec.stats or "fusion/0" not in rec.stats:
        missing.append("the end-of-session statistics (step latency, sweeps, messages)")
    missing.append("the MCAP summary section")
    return {
        "steps": len(have),
        "expected_steps": want,
        "missing_steps": _ranges(lost),
        "missing": missing,
        "why": rec.truncated,
    }


def truncation_text(t: dict) -> str:
    of = f" of its {t['expected_steps']}" if t["expected_steps"] is not None else ""
    return f"TRUNCATED: {t['steps']}{of} steps; missing {', '.join(t['missing'])}"


def make_report(path: Path, out: Path, quiet: bool = True) -> dict:
    """Write every file of the report of ``path`` into ``out``; returns report.json's content."""
    from activesense.runtime import sessionfile as sf
    from activesense.runtime.summary import summarize

    rec = sf.read(path, hardware=False)
    if not rec.posterior and not rec.belief:
        why = f" ({rec.truncated})" if rec.truncated else ""
        raise ValueError(f"{path}: no fusion estimates (posterior or target belief) recorded{why}")
    scn = rec.scenario or {}
    dt = scn.get("dt")
    s = series(rec)
    lat, sw = _stats_arrays(rec)
    try:
        summary = summarize(path)
    except Exception as exc:  # noqa: BLE001 - e.g. a file cut short (no MCAP summary section)
        summary = {"steps": len(s["steps"]), "summary_error": str(exc)}
    cut = truncation(rec, s["steps"])
    if cut is not None:
        summary["truncated"] = cut
    plt = common.pyplot()
    tasks = [("trajectories.png", lambda p: fig_trajectories(plt, s, p))]
    tasks.append(("covariance.png", lambda p: fig_covariance(plt, s, p, dt)))
    tasks.append(("error.png", lambda p: fig_error(plt, s, p, dt)))
    if sw.size:
        ms = (scn.get("ring") or {}).get("max_sweeps")
        tasks.append(("sweeps.png", lambda p: fig_sweeps(plt, sw, p, ms)))
    if lat.size:
        tasks.append(("latency.png", lambda p: fig_latency(plt, lat, p)))
    figs = [fn(out / name) for name, fn in common.progress(tasks, desc="report", quiet=quiet)]
    data = write_tables(out, s, lat, sw, dt)
    result = {
        "session": str(path),
        "session_id": rec.session,
        "scenario": scn.get("name", ""),
        "summary": summary,
        "figures": [p.name for p in figs],
        "data": [p.name for p in data] + ["report.json"],
    }
    if cut is not None:
        result["truncated"] = cut
    data.append(common.write_json(out / "report.json", result))
    title = f"{scn.get('name', path.parent.name)} ({rec.session})"
    sub = f"{path}: {scn.get('description', '')}".rstrip(": ")
    if cut is not None:  # the scenario's description may name its full length
        title = f"{title}, {truncation_text(cut)}"
        sub = f"{sub}. This file is cut short ({cut['why']})."
    write_html(out, title, sub, summary, figs, data)
    result["index"] = "index.html"
    return result


def main(args: argparse.Namespace) -> int:
    from activesense.runtime.sessionfile import first_segment

    path = first_segment(args.session)
    if not path.is_file():
        print(f"activesense report: no file {path}", file=sys.stderr)
        return 2
    try:
        out = common.out_dir(args.out or path.parent / "report")
    except OSError as exc:
        print(f"activesense report: --out {str(args.out or path.parent / 'report')!r}: "
              f"cannot be made ({exc.strerror})", file=sys.stderr)  # fmt: skip
        return 2
    try:
        result = make_report(path, out, quiet=args.quiet or args.json)
    except ValueError as exc:
        print(f"activesense report: {exc}", file=sys.stderr)
        return 2
    if "truncated" in result:
        print(f"activesense report: {path}: {truncation_text(result['truncated'])}; "
              f"{result['truncated']['why']}", file=sys.stderr)  # fmt: skip
    if args.json:
        print(common.dumps_json(result))
    elif not args.quiet:
        from activesense.runtime.summary import table

        head, rows = table(result["summary"])
        common.print_table(head, rows)
        print(f"\nwrote {out / 'index.html'} ({len(result['figures'])} figures, CSV and JSON)")
    return 0
