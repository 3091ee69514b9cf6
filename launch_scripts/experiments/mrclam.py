"""``activesense experiment mrclam``: CL on UTIAS MR.CLAM vs odometry only (RMSE, NEES, plots).

The noise model is fitted on the dataset itself (:mod:`activesense.datasets.mrclam_noise`):
on its first ``--train-seconds``, each robot's odometry is calibrated (scale on v, scale and
bias on omega, least squares against ground truth; ``--no-calibration`` skips it), then the
noise is fitted on the calibrated residuals (pooled over the robots, on the ``--horizon``),
and the three filters propagate the calibrated commands over the rest. Checks of the
procedure's generality (unless ``--no-checks``): the same split fitted per robot, and each
half of the time range fitted and evaluated on the other half. ``--noise SV,SW,SR,SB``
skips the fit (fixed values).

Robots are numbered 0..N-1 in every output (robot i is the dataset's ``Robot{i+1}``).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    print_table,
    pyplot,
    write_csv,
    write_json,
)

DEFAULT_DATASET = "../shared/data/mrclam/Dataset6"


def _noise_type(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected 4 numbers SIGMA_V,SIGMA_W,SIGMA_RANGE,SIGMA_BEARING"
        ) from None
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected 4 numbers SIGMA_V,SIGMA_W,SIGMA_RANGE,SIGMA_BEARING, "
            f"got {len(vals)}"
        )
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from activesense.experiments.mrclam import HORIZON_S, HORIZONS, TRAIN_S

    parser.add_argument("--dataset", default=DEFAULT_DATASET, help="an MR.CLAM dataset folder")
    parser.add_argument("--dt", type=float, default=0.05, help="fusion step (s)")
    parser.add_argument("--start", type=float, default=0.0, help="skip this many seconds")
    parser.add_argument("--duration", type=float, default=None, help="only this many seconds")
    parser.add_argument(
        "--train-seconds",
        type=float,
        default=TRAIN_S,
        help=f"fit the noise on the first this many seconds, evaluate on the rest ({TRAIN_S:g})",
    )
    parser.add_argument(
        "--horizon",
        type=float,
        default=HORIZON_S,
        help=f"horizon (s) the noise is fitted on (default {HORIZON_S:g})",
    )
    parser.add_argument(
        "--choose-horizon",
        action="store_true",
        help=f"instead of --horizon: the one of {', '.join(f'{h:g}' for h in HORIZONS)} s whose "
        "training-part NEES is closest to 3 in its worst mode, chosen per split on its own "
        "training part",
    )
    parser.add_argument(
        "--noise",
        type=_noise_type,
        default=None,
        metavar="SV,SW,SR,SB",
        help="fixed noise instead of the fit: sigma_v (m/s), sigma_w (rad/s), range (m), "
        "bearing (rad)",
    )
    parser.add_argument("--sigma-v", type=float, default=None, help="odometry v noise (m/s)")
    parser.add_argument("--sigma-w", type=float, default=None, help="odometry omega noise (rad/s)")
    parser.add_argument(
        "--sigma-range", type=float, default=None, help="range noise of both kinds (m)"
    )
    parser.add_argument(
        "--sigma-bearing", type=float, default=None, help="bearing noise of both kinds (rad)"
    )
    parser.add_argument("--gate", type=float, default=None, help="chi2 gate probability")
    parser.add_argument(
        "--method",
        choices=("qr-modified", "qr-standard", "batch", "sequential", "information"),
        default="qr-modified",
        help="cl_update method (activesense.cl.update.METHODS)",
    )
    parser.add_argument(
        "--no-calibration",
        action="store_true",
        help="propagate the raw commanded velocities (no odometry calibration before the fit)",
    )
    parser.add_argument(
        "--no-consistency",
        action="store_true",
        help="keep the measurement noise of the residual fit (no scaling to a consistent "
        "filter on the training part)",
    )
    parser.add_argument(
        "--no-checks",
        action="store_true",
        help="skip the generality checks (per-robot fit; halves fitted on each other)",
    )
    add_output_arguments(parser, "results/mrclam")


def _overrides(args) -> dict:
    return {
        k: v
        for k, v in (
            ("sigma_v", args.sigma_v),
            ("sigma_w", args.sigma_w),
            ("sigma_range", args.sigma_range),
            ("sigma_bearing", args.sigma_bearing),
            ("sigma_range_landmark", args.sigma_range),
            ("sigma_bearing_landmark", args.sigma_bearing),
        )
        if v is not None
    }


def _base(args):
    from activesense.experiments.mrclam import NOISE_FIELDS, MrclamConfig

    kw = {"method": args.method}
    if args.gate is not None:
        kw["gate_prob"] = args.gate
    if args.noise is not None:
        kw.update(dict(zip(NOISE_FIELDS, args.noise, strict=True)))
    return MrclamConfig(**kw)


def _evaluate(run, cfg, modes, bar):
    from activesense.experiments.mrclam import evaluate, run_filter

    out = {}
    for mode in modes:
        est = run_filter(run, cfg, mode)
        out[mode] = {"est": est, "eval": evaluate(run, est)}
        bar()
    return out


def _row(label, mode, r, N):
    ev = r["eval"]
    return (
        [label, mode, *np.round(ev["rmse"], 4), round(float(ev["rmse"].mean()), 4)]
        + [*np.round(ev["nees"], 2), round(float(np.mean(ev["nees"])), 2)]
        + [r["est"]["accepted"], r["est"]["rejected"]]
    )


def _fit_text(fit) -> str:
    def f(vals):
        return ",".join(f"{v:.4g}" for v in (vals[:1] if fit.pooled else vals))

    text = (
        f"sigma_v {f(fit.sigma_v)} m/s, sigma_w {f(fit.sigma_w)} rad/s; robots: "
        f"sigma_range {f(fit.sigma_range)} m (white {f(fit.sigma_range_white)}), "
        f"sigma_bearing {f(fit.sigma_bearing)} rad (white {f(fit.sigma_bearing_white)}); "
        f"landmarks: sigma_range {f(fit.sigma_range_landmark)} m "
        f"(white {f(fit.sigma_range_landmark_white)}), sigma_bearing "
        f"{f(fit.sigma_bearing_landmark)} rad (white {f(fit.sigma_bearing_landmark_white)})"
    )
    if fit.consistency:
        text += "; scaled to a consistent filter on the training part: " + ", ".join(
            f"{kind} x{c['scale']:.3g} (NEES {c['nees_before']:.2f} -> {c['nees']:.2f})"
            for kind, c in fit.consistency.items()
        )
    return text


def _calib_text(c) -> str:
    return "; ".join(
        f"robot{i} a_v {a:.4f}+-{sa:.4f} a_w {b:.4f}+-{sb:.4f} c_w {cw:+.5f}+-{sc:.5f} rad/s"
        for i, (a, sa, b, sb, cw, sc) in enumerate(
            zip(
                c.scale_v, c.se_scale_v, c.scale_w, c.se_scale_w, c.bias_w, c.se_bias_w,
                strict=True,
            )
        )
    )  # fmt: skip


def main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from activesense.datasets import align, dataset_name, load_mrclam, sub_run
    from activesense.datasets.mrclam_noise import calibrated
    from activesense.experiments.mrclam import CONFIGS, choose_fitted_config, fitted_config

    def fail(msg: str) -> int:
        print(f"activesense experiment mrclam: {msg}", file=sys.stderr)
        return 2

    try:
        base = _base(args)
        replace(base, **_overrides(args))  # validated before any work
    except ValueError as exc:
        return fail(str(exc))
    t0 = time.perf_counter()
    name = dataset_name(args.dataset)
    try:  # a file cut short, a garbage line, a file with no data: its name and line
        data = load_mrclam(args.dataset)
    except (OSError, ValueError) as exc:
        return fail(f"--dataset {args.dataset!r}: {exc}")
    try:
        run = align(data, args.dt, start=args.start, duration=args.duration)
    except ValueError as exc:
        return fail(str(exc))
    dt = float(args.dt)
    T = len(run.times)
    span = float(run.times[-1] - run.times[0])
    k_train = int(round(args.train_seconds / dt))
    if not 1 <= k_train <= T - 2:
        return fail(
            f"--train-seconds {args.train_seconds!r}: must leave a part of the {span:.1f} s "
            "run to evaluate on"
        )
    fitted = args.noise is None
    checks = fitted and not args.no_checks
    k_half = (T - 1) // 2
    splits = [("first", (0.0, k_train * dt), k_train, T - 1, True)]
    if checks:
        splits += [
            ("first-per-robot", (0.0, k_train * dt), k_train, T - 1, False),
            ("half1->half2", (0.0, k_half * dt), k_half, T - 1, True),
            ("half2->half1", (k_half * dt, (T - 1) * dt), 0, k_half, True),
        ]
    if not args.quiet:
        print(f"MR.CLAM {name}: {span:.1f} s, dt {dt:g} s, robots 0..{data.n_robots - 1}")
    total = len(splits) * len(CONFIGS)
    done = [0]

    def bar() -> None:
        done[0] += 1
        if not args.quiet:
            print(f"  mrclam: {done[0]}/{total} filter runs, {time.perf_counter() - t0:.0f} s")

    over = _overrides(args)
    N = data.n_robots
    rows, fits, results, evals = [], {}, None, {}
    chosen: dict[str, dict] = {}
    for label, train, k0, k1, pooled in splits:
        if fitted:
            horizon = args.horizon
            fit_kw = {"pooled": pooled, "base": base, "calibrate": not args.no_calibration,
                   "consistent": not args.no_consistency}  # fmt: skip
            try:
                if args.choose_horizon:  # the chosen horizon's fit comes with it
                    horizon, table, cfg, fit = choose_fitted_config(run, train, **fit_kw)
                    chosen[label] = {"horizon_s": horizon, "training_nees": table}
                    if not args.quiet:
                        print(f"  {label}: horizon {horizon:g} s chosen on {train}: {table}")
                else:
                    cfg, fit = fitted_config(run, train, horizon, **fit_kw)
            except ValueError as exc:
                return fail(f"noise fit on {train}: {exc}")
            fits[label] = fit.as_dict()
            calib = fit.calibration
            if not args.quiet:
                print(f"  fit {label} on {train[0]:.0f}-{train[1]:.0f} s: {_fit_text(fit)}")
                if calib is not None:
                    print(f"    calibration: {_calib_text(calib)}")
        else:
            cfg, calib = base, None
        cfg = replace(cfg, **over)
        ev_run = sub_run(calibrated(run, calib), k0, k1)
        if np.any(np.isnan(ev_run.truth[0])):
            return fail(f"{label}: no ground truth of every robot at {k0 * dt:.1f} s")
        res = _evaluate(ev_run, cfg, CONFIGS, bar)
        evals[label] = {
            "train_s": list(train) if fitted else None,
            "eval_s": [k0 * dt, k1 * dt],
            "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
            "results": {
                m: {
                    "rmse": r["eval"]["rmse"],
                    "rmse_mean": float(r["eval"]["rmse"].mean()),
                    "nees": r["eval"]["nees"],
                    "nees_mean": float(np.mean(r["eval"]["nees"])),
                    "accepted": r["est"]["accepted"],
                    "rejected": r["est"]["rejected"],
                }
                for m, r in res.items()
            },
        }
        rows += [_row(label, m, r, N) for m, r in res.items()]
        if results is None:
            results, main_run = res, ev_run
    if results is None or main_run is None:  # the splits list always holds the main split
        raise RuntimeError("experiment mrclam: no evaluation run")
    out = out_dir(args.out)
    header = ["fit", "mode"] + [f"rmse_robot{i}" for i in range(N)] + ["rmse_mean"]
    header += [f"nees_robot{i}" for i in range(N)] + ["nees_mean", "accepted", "rejected"]
    write_csv(out / "mrclam.csv", header, rows)
    # Time series of position errors of the main split (one column per mode and robot).
    ts_header = ["t"] + [f"{m}_robot{i}" for m in results for i in range(N)]
    ts = np.column_stack(
        [main_run.times - run.times[0]] + [results[m]["eval"]["err"] for m in results]
    )
    write_csv(out / "mrclam_errors.csv", ts_header, np.round(ts[:: max(1, int(1 / dt))], 4))
    summary = {
        "dataset": name,
        "dataset_folder": str(args.dataset),
        "robots": {f"robot{i}": f"Robot{i + 1}" for i in range(N)},
        "dt": dt,
        "start": args.start,
        "duration_s": span,
        "train_seconds": k_train * dt if fitted else None,
        "horizon_s": (None if args.choose_horizon else args.horizon) if fitted else None,
        "horizon_chosen": chosen,
        "noise": "fitted" if fitted else "fixed (--noise)",
        "calibration": fitted and not args.no_calibration,
        "fits": fits,
        "dropped_unknown_barcodes": data.dropped,
        "runs": evals,
        "results": evals["first"]["results"],
        "elapsed_s": time.perf_counter() - t0,
    }
    write_json(out / "mrclam.json", summary)
    how = "noise fitted" if fitted else "noise fixed"
    if fitted and not args.no_calibration:
        how += ", odometry calibrated"
    _plot(out, main_run, results, name, evals["first"]["eval_s"], how)
    if args.json:
        print(dumps_json(summary))
    else:
        keep = [0, 1, *range(2, 3 + N), 3 + 2 * N, 4 + 2 * N, 5 + 2 * N]
        short = [header[j] for j in keep]
        print_table(short, [[r[j] for j in keep] for r in rows])
        print(f"wrote {out}/mrclam.csv, mrclam.json, mrclam_trajectories.png, mrclam_errors.png")
    return 0


def _plot(out, run, results, name, eval_s, how):
    plt = pyplot()
    N = run.truth.shape[1]
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 5.5), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (mode, r) in zip(axes[0], results.items(), strict=True):
        for i in range(N):
            c = colors[i % len(colors)]
            ax.plot(run.truth[:, i, 0], run.truth[:, i, 1], "-", color=c, lw=0.8, alpha=0.5)
            ax.plot(
                r["est"]["x"][:, i, 0],
                r["est"]["x"][:, i, 1],
                "--",
                color=c,
                lw=0.8,
                label=f"robot {i}: {r['eval']['rmse'][i]:.2f} m",
            )
        ax.plot(run.landmarks[:, 0], run.landmarks[:, 1], "k*", ms=6, label="landmarks")
        ax.set_title(f"MR.CLAM {name}, {mode}\n(solid: ground truth, dashed: estimate)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out / "mrclam_trajectories.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 4))
    t = run.times - run.times[0] + eval_s[0]
    for mode, r in results.items():
        ax.semilogy(t, np.nanmean(r["eval"]["err"], axis=1), label=mode)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean position error (m)")
    ax.set_title(f"MR.CLAM {name}: evaluated on {eval_s[0]:.0f}-{eval_s[1]:.0f} s ({how})")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "mrclam_errors.png", dpi=110)
    plt.close(fig)
