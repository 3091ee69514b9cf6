"""The time series behind docs/formation_2000_seed5.png (docs/results.md, "The formation
scenario"): per follower and step, the true and estimated relative pose to the leader, its
covariance, NEES, distance to its slot.

    python -P docs/formation_2000.py run OUT_DIR [SEED]      # 2,000 steps of this checkout
    python -P docs/formation_2000.py plot MAIN_DIR FIXED_DIR OUT_DIR

(main's series: the same ``run`` with PYTHONPATH at an export of main's activesense/,
``git archive main activesense | tar -x -C DIR``.)
"""

import sys
from pathlib import Path

import numpy as np

COLS = (
    "follower,k,true_x,true_y,true_phi,est_x,est_y,est_phi,sd_x,sd_y,sd_phi,nees,slot_dist,"
    "rel_err,cl_rel_err,leader_th,follower_th"
)


def run(out: Path, seed: int | None) -> None:
    from activesense.estimation import planar
    from activesense.estimation.angles import wrap_angle
    from activesense.estimation.metrics import to_local
    from activesense.runtime import inprocess
    from activesense.runtime import scenario as sc
    from activesense.runtime.summary import by_type, read

    scn = sc.load("formation").with_overrides(steps=2000, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    inprocess.run(scn, out)
    types = ("truth", "relative_pose", "posterior")
    t = by_type(read(out / "session.mcap", types=types, viz=False)["wire"])
    truth = {k: es[0].msg for (_, k), es in t["truth"].items()}
    post = {k: es[0].msg for (_, k), es in t["posterior"].items()}
    rows = []
    for (sender, k), es in sorted(t["relative_pose"].items()):
        i = int(sender.split("/")[1])
        L, F = truth[k].poses[0], truth[k].poses[i]
        p, phi = to_local(L, F[:2]), wrap_angle(F[2] - L[2])
        x, P = es[0].msg.x, es[0].msg.P
        e = np.r_[p - x[:2], wrap_angle(phi - x[2])]
        cl = to_local(post[k].x[0], post[k].x[i][:2])
        slot = planar.formation_slot(i, scn.formation.distance)
        rows.append(
            [i, k, *p, phi, *x, *np.sqrt(np.diag(P)), float(e @ np.linalg.solve(P, e)),
             np.hypot(*(p - slot)), np.hypot(*e[:2]), np.hypot(*(cl - p)), L[2], F[2]]
        )  # fmt: skip
    A = np.array(rows)
    np.savetxt(out / "series.csv", A, delimiter=",", header=COLS, comments="", fmt="%.6g")
    print("wrote", out / "series.csv")


def plot(main: Path, fixed: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for tag, d, c in (("main", main, "tab:red"), ("fixed", fixed, "tab:blue")):
        A = np.loadtxt(d / "series.csv", delimiter=",", skiprows=1)
        for i, ls in ((1, "-"), (2, ":")):
            B = A[A[:, 0] == i]
            lab = f"{tag}, follower {i}"
            ax[0].semilogy(B[:, 1], B[:, 13], ls, color=c, lw=0.8, label=lab)
            ax[1].semilogy(B[:, 1], B[:, 11], ls, color=c, lw=0.8, label=lab)
            ax[2].plot(B[:, 1], B[:, 12], ls, color=c, lw=0.8, label=lab)
    ax[0].set_ylabel("relative-position error (m)")
    ax[1].set_ylabel("NEES (3 dof)")
    ax[1].axhline(3.0, color="k", lw=0.5)
    ax[2].set_ylabel("distance to slot (m)")
    ax[2].axhline(0.3, color="k", lw=0.5)
    ax[2].set_xlabel("step k (dt = 0.5 s)")
    ax[0].legend(fontsize=7, ncol=2)
    ax[0].set_title("formation, 2,000 steps: main (leader on its estimate) vs fixed (on its plan)")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    print("wrote", out)


if __name__ == "__main__":
    if sys.argv[1] == "run":
        run(Path(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else None)
    else:
        plot(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]))
