"""``activesense bench cl``: speed ratios of the CL QR and update, from one run.

* SuiteSparseQR / Modified Householder QR on the same all-pairs Jacobian at N = 100 and 300
  (goal >= 5x and >= 10x; the dissertation reached about 1.3x and 1.8x); SuiteSparseQR gets
  the CSR matrix, the Modified Householder QR the same matrix as its 2 x 3 blocks
  (:func:`activesense.cl.modified_householder_qr_blocks`, the path ``cl_update`` uses);
* the Modified Householder QR at N = 1000: runtime (goal < 60 s; dissertation 343 s) and peak
  memory (goal < 4 GB), measured in a child process (peak RSS) and with tracemalloc;
* a full CL update at N = 100 with all pairs: sequential EKF / QR-compressed (goal >= 10x);
* the fusion center's call at N = 3, 10, 20 (all pairs, the runtime's noise, chi2 gate):
  ``cl_update`` batch EKF / qr-modified, median of ``--small-calls`` calls each (no goal: the
  runtime's step budget is 15 ms end to end; the QR update should stay well under 1 ms).

BLAS is pinned to one thread (``--threads``, default 1: ``OPENBLAS_NUM_THREADS`` and friends
are set before numpy is imported) so that CPU seconds are comparable across the cases.
"""

from __future__ import annotations

import argparse
import sys
import time

from activesense.launch_scripts.common import (
    add_output_arguments,
    dumps_json,
    out_dir,
    pin_blas_threads,
    print_table,
    write_json,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the fast cases (median)")
    parser.add_argument("--big-n", type=int, default=1000, help="team size of the large MHQR run")
    parser.add_argument("--skip-big", action="store_true", help="skip the N = 1000 run")
    parser.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    parser.add_argument(
        "--small-calls", type=int, default=200, help="calls per case of the small-N rows"
    )
    add_output_arguments(parser, "results/bench-cl")


def _median_time(fn, repeats):
    """Median (wall, CPU) seconds of ``fn()``; CPU time (this process, BLAS pinned to one
    thread) is what the ratios use: it is far less sensitive to other load on the machine."""
    import numpy as np

    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))


def _random_jacobians(N, rng, csr=True):
    """The all-pairs Jacobian at random poses, drawn exactly as
    :func:`activesense.experiments.cl_qr.random_jacobian` draws them: ``(CSR or None, blocks)``.
    SuiteSparseQR factors the CSR matrix, the Modified Householder QR the same matrix held as
    its 2 x 3 blocks (:func:`activesense.cl.jacobian_blocks`)."""
    import numpy as np

    from activesense.cl import all_pairs, jacobian, jacobian_blocks

    side = 10.0 * np.sqrt(N)
    poses = np.c_[rng.uniform(0.0, side, (N, 2)), rng.uniform(-np.pi, np.pi, N)]
    pairs = all_pairs(N)
    return (jacobian(poses, pairs) if csr else None), jacobian_blocks(poses, pairs)


def _big_child(N, queue):
    import resource
    import tracemalloc

    import numpy as np

    from activesense.cl import modified_householder_qr_blocks
    from activesense.cl._kernel import warm_up

    warm_up()  # load the compiled kernels (numba cache) before the clock starts
    _, Hb = _random_jacobians(N, np.random.default_rng(1000), csr=False)
    tracemalloc.start()
    t = time.perf_counter()
    cpu = time.process_time()
    R, perm, rank = modified_householder_qr_blocks(Hb)
    dt = time.perf_counter() - t
    cpu = time.process_time() - cpu
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB
    queue.put(
        {
            "N": N,
            "seconds": dt,
            "cpu_seconds": cpu,
            "rank": int(rank),
            "tracemalloc_peak_bytes": peak,
            "peak_rss_bytes": rss,
            "H_shape": list(Hb.shape),
            "H_pairs": len(Hb.a),
        }
    )


def main(args: argparse.Namespace) -> int:
    pin_blas_threads(args.threads, force=True)
    import multiprocessing as mp

    import numpy as np

    from activesense.cl import (
        RelativeObservations,
        all_pairs,
        cl_update,
        modified_householder_qr_blocks,
        relative_predict,
    )
    from activesense.cl._kernel import warm_up
    from activesense.experiments.cl_qr import factor, suitesparse_available

    warm_up()  # load the compiled kernels (numba cache) before any clock starts

    results = {"threads": args.threads, "timing": "ratios of median CPU seconds (wall also kept)"}
    rows = []
    rng = np.random.default_rng(0)
    if suitesparse_available():
        for N, goal in ((100, 5.0), (300, 10.0)):
            H, Hb = _random_jacobians(N, rng)
            w_mh, c_mh = _median_time(
                lambda Hb=Hb: modified_householder_qr_blocks(Hb), args.repeats
            )
            w_ss, c_ss = _median_time(
                lambda H=H: factor("suitesparse", H), 1 if N >= 300 else args.repeats
            )
            results[f"suitesparse_over_modified_N{N}"] = {
                "suitesparse_cpu_s": c_ss,
                "modified_cpu_s": c_mh,
                "suitesparse_wall_s": w_ss,
                "modified_wall_s": w_mh,
                "ratio_cpu": c_ss / c_mh,
                "ratio_wall": w_ss / w_mh,
                "goal": goal,
            }
            rows.append(
                [
                    f"SuiteSparseQR / MHQR, N={N}",
                    c_ss,
                    c_mh,
                    c_ss / c_mh,
                    w_ss / w_mh,
                    f">= {goal:g}x",
                ]
            )
    else:
        print(
            "bench cl: sparseqr (SuiteSparseQR) not importable: skipping the SuiteSparseQR ratios "
            "(apt-get install libsuitesparse-dev; pip install '.[suitesparse]')",
            file=sys.stderr,
        )
        results["suitesparse"] = "skipped: sparseqr not importable"
    # Full CL update at N = 100, all pairs: sequential EKF vs QR-compressed (MHQR).
    N = 100
    x = np.c_[rng.uniform(0, 100, (N, 2)), rng.uniform(-np.pi, np.pi, N)].ravel()
    A = rng.standard_normal((3 * N, 3 * N)) * 0.05
    P = A @ A.T + 0.01 * np.eye(3 * N)
    pairs = all_pairs(N)
    z = relative_predict(x.reshape(N, 3), pairs) + rng.normal(0, 0.01, (len(pairs), 2))
    rel = RelativeObservations(pairs, z, np.tile(np.diag([0.01**2, 0.01**2]), (len(pairs), 1, 1)))
    w_qr, c_qr = _median_time(lambda: cl_update(x, P, rel, method="qr-modified"), args.repeats)
    w_seq, c_seq = _median_time(lambda: cl_update(x, P, rel, method="sequential"), 1)
    results["update_N100"] = {
        "sequential_cpu_s": c_seq,
        "qr_modified_cpu_s": c_qr,
        "sequential_wall_s": w_seq,
        "qr_modified_wall_s": w_qr,
        "ratio_cpu": c_seq / c_qr,
        "ratio_wall": w_seq / w_qr,
        "goal": 10.0,
    }
    rows.append(
        ["sequential EKF / QR update, N=100", c_seq, c_qr, c_seq / c_qr, w_seq / w_qr, ">= 10x"]
    )
    # The fusion center's call at runtime team sizes (activesense.roles.fusion.step):
    # all pairs within range, the scenario's noise broadcast, chi2 gate at 0.99.
    for N in (3, 10, 20):
        x = np.c_[rng.uniform(0, 20, (N, 2)), rng.uniform(-np.pi, np.pi, N)].ravel()
        A = rng.standard_normal((3 * N, 3 * N)) * 0.05
        P = A @ A.T + 0.01 * np.eye(3 * N)
        pairs = all_pairs(N)
        z = relative_predict(x.reshape(N, 3), pairs) + rng.normal(0, 0.02, (len(pairs), 2))
        R = np.broadcast_to(np.diag([0.05**2, 0.02**2]), (len(pairs), 2, 2))
        rel = RelativeObservations(pairs, z, R)
        for method in ("qr-modified", "batch"):  # warm: caches, first-call imports
            cl_update(x, P, rel, method=method, gate_prob=0.99)
        w_qr, c_qr = _median_time(
            lambda x=x, P=P, rel=rel: cl_update(x, P, rel, method="qr-modified", gate_prob=0.99),
            args.small_calls,
        )
        w_b, c_b = _median_time(
            lambda x=x, P=P, rel=rel: cl_update(x, P, rel, method="batch", gate_prob=0.99),
            args.small_calls,
        )
        results[f"update_small_N{N}"] = {
            "batch_cpu_s": c_b,
            "qr_modified_cpu_s": c_qr,
            "batch_wall_s": w_b,
            "qr_modified_wall_s": w_qr,
            "ratio_cpu": c_b / c_qr,
            "ratio_wall": w_b / w_qr,
            "calls": args.small_calls,
        }
        rows.append([f"batch EKF / QR update, N={N}", c_b, c_qr, c_b / c_qr, w_b / w_qr, "-"])
    if not args.skip_big:
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        p = ctx.Process(target=_big_child, args=(args.big_n, q))
        p.start()
        big = q.get()
        p.join()
        results["modified_big"] = big
        rows.append(
            [
                f"MHQR N={args.big_n} (CPU s; peak RSS GB)",
                big["cpu_seconds"],
                big["peak_rss_bytes"] / 1e9,
                "",
                "",
                "< 60 s, < 4 GB",
            ]
        )
    out = out_dir(args.out)
    write_json(out / "bench_cl.json", results)
    if args.json:
        print(dumps_json(results))
    else:
        print_table(
            [
                "case",
                "baseline CPU s / value",
                "ours CPU s / value2",
                "ratio CPU",
                "ratio wall",
                "goal",
            ],
            rows,
        )
        if "modified_big" in results:
            b = results["modified_big"]
            print(
                f"MHQR N={b['N']}: H {b['H_shape']} ({b['H_pairs']} 2 x 3 block pairs), "
                f"{b['seconds']:.1f} s "
                f"(CPU {b['cpu_seconds']:.1f} s), "
                f"rank {b['rank']}, peak RSS {b['peak_rss_bytes'] / 1e9:.2f} GB, "
                f"tracemalloc peak {b['tracemalloc_peak_bytes'] / 1e9:.2f} GB"
            )
    return 0
