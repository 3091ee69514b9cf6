"""Every flag and file is checked before anything starts: one table over every command (run,
experiment, bench, report, replay) and every class of bad value (negative, NaN, wrong type,
missing path, impossible path, busy port, bad endpoint, bad name). Each case runs the real
command line in a subprocess, in an empty working folder, and must exit 2 with a message
naming the flag, with no traceback, no folder made and no process started (an audit hook in
the command's interpreter reports every fork, exec and subprocess)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from activesense.datasets.mrclam import MrclamFileError
from activesense.launch_scripts import validate

#: the real command line, with an audit hook that reports any process it would start
HOOKED_CLI = r"""
import os, sys
def _hook(event, args):
    if event in ("os.fork", "os.forkpty", "os.posix_spawn", "os.spawn", "os.exec",
                 "os.system", "subprocess.Popen"):
        os.write(2, ("\nSPAWNED %s %.200r\n" % (event, args)).encode())
sys.addaudithook(_hook)
from activesense.launch_scripts.cli import main
sys.exit(main(sys.argv[1:]))
"""

# (id, command line, what the message must name). Placeholders: {file} an existing text file,
# {dir} an existing folder, {missing} a path that does not exist, {mcap} a file that starts
# as an MCAP file, {busy} a port something listens on, {data} an MR.CLAM-shaped folder, {bad}
# one whose Robot1_Odometry.dat has a garbage line 6.
CASES = [
    # run
    ("run-negative-lease", "run --lease-ms -5", "--lease-ms"),
    ("run-type-lease", "run --lease-ms abc", "--lease-ms"),
    ("run-negative-steps", "run --steps -3", "--steps"),
    ("run-zero-robots", "run --robots 0", "--robots"),
    ("run-negative-seed", "run --seed -1", "--seed"),
    ("run-negative-rate", "run --rate -1", "--rate"),
    ("run-nan-rate", "run --rate nan", "--rate"),
    ("run-inf-rate", "run --rate inf", "--rate"),
    ("run-endpoint", "run --connect notanendpoint", "--connect"),
    ("run-endpoint-protocol", "run --connect foo/127.0.0.1:7447", "--connect"),
    ("run-endpoint-port", "run --connect tcp/127.0.0.1:99999", "--connect"),
    ("run-endpoint-no-port", "run --connect tcp/127.0.0.1", "--connect"),
    ("run-secure-connect", "run --secure --connect tcp/127.0.0.1:7447", "--connect"),
    ("run-live-range", "run --live 99999", "--live"),
    ("run-live-zero", "run --live 0", "--live"),
    ("run-live-type", "run --live abc", "--live"),
    ("run-live-busy", "run --live {busy}", "--live"),
    ("run-log-level", "run --log-level LOUD", "--log-level"),
    ("run-missing-scenario", "run {missing}.toml", "<scenario>"),
    ("run-missing-dataset", "run mrclam --dataset {missing}", "--dataset"),
    ("run-out-file", "run --out {file}", "--out"),
    ("run-out-under-file", "run --out {file}/s", "--out"),
    ("run-out-impossible", "run --out /proc/activesense-test/s", "--out"),
    ("run-out-exists", "run --out {dir}", "--out"),
    ("run-inprocess-out-exists", "run --inprocess --out {dir}", "--out"),
    ("run-bad-session", "run --session a/b", "--session"),
    ("run-set-unknown-key", "run --set robots.nope=3", "robots.nope=3"),
    ("run-set-unknown-table", "run --set nope.count=3", "nope.count=3"),
    ("run-set-not-a-table", "run --set steps.x=1", "steps.x=1"),
    ("run-set-out-of-range", "run --set robots.count=0", "--set robots.count=0"),
    ("run-set-type", "run --set ring.rtol=abc", "--set ring.rtol='abc'"),
    ("run-set-list-type", "run --set target.x0=[1,2]", "target.x0=[1, 2]"),
    ("run-set-no-value", "run --set robots.count", "--set: 'robots.count'"),
    ("run-set-bad-key", "run --set robots..count=3", "--set: 'robots..count=3'"),
    # experiment
    ("tracking-zero-trials", "experiment tracking-2 --trials 0", "--trials"),
    ("tracking-negative-steps", "experiment tracking-3 --steps -5", "--steps"),
    ("tracking-type-steps", "experiment tracking-2 --steps 1.5", "--steps"),
    ("tracking-methods", "experiment tracking-2 --methods NOPE", "--methods"),
    ("tracking-out-file", "experiment tracking-2 --out {file}", "--out"),
    ("pioneer-zero-trials", "experiment pioneer --trials 0", "--trials"),
    ("mrclam-missing", "experiment mrclam --dataset {missing}", "--dataset"),
    ("mrclam-not-a-dataset", "experiment mrclam --dataset {dir}", "--dataset"),
    ("mrclam-garbage-line", "experiment mrclam --dataset {bad}", "Robot1_Odometry.dat, line 6"),
    ("mrclam-nan-dt", "experiment mrclam --dataset {data} --dt nan", "--dt"),
    ("mrclam-negative-dt", "experiment mrclam --dataset {data} --dt -0.1", "--dt"),
    ("mrclam-negative-sigma", "experiment mrclam --dataset {data} --sigma-v -1", "--sigma-v"),
    ("mrclam-gate", "experiment mrclam --dataset {data} --gate 1.5", "--gate"),
    ("mrclam-method", "experiment mrclam --dataset {data} --method nope", "--method"),
    ("mrclam-train", "experiment mrclam --dataset {data} --train-seconds -5", "--train-seconds"),
    ("mrclam-zero-horizon", "experiment mrclam --dataset {data} --horizon 0", "--horizon"),
    ("mrclam-noise-count", "experiment mrclam --dataset {data} --noise 0.1,0.1,0.1", "--noise"),
    ("mrclam-noise-neg", "experiment mrclam --dataset {data} --noise 0.1,0.1,-1,0.1", "--noise"),
    ("mrclam-noise-nan", "experiment mrclam --dataset {data} --noise 0.1,nan,0.1,0.1", "--noise"),
    ("consistency-runs", "experiment consistency --runs 0", "--runs"),
    ("consistency-scenario", "experiment consistency --scenario {missing}.toml", "--scenario"),
    ("multistep-nan-q", "experiment multistep --qs 1 nan", "--qs"),
    ("multistep-workers", "experiment multistep --workers 0", "--workers"),
    ("multistep-methods", "experiment multistep --methods NOPE", "--methods"),
    ("multistep-rho-sigmas", "experiment multistep --rho-sigmas -1", "--rho-sigmas"),
    ("multistep-p0", "experiment multistep --p0 4 4 0 100", "--p0"),
    ("multistep-bootstrap", "experiment multistep --bootstrap 50", "--bootstrap"),
    ("cl-qr-methods", "experiment cl-qr --methods modified,NOPE", "--methods"),
    ("cl-qr-ns", "experiment cl-qr --ns 3,-4", "--ns"),
    ("cl-qr-cell-budget", "experiment cl-qr --cell-budget 0", "--cell-budget"),
    ("cl-qr-nan-cell-budget", "experiment cl-qr --cell-budget nan", "--cell-budget"),
    ("cl-qr-max-generic", "experiment cl-qr --max-generic 0", "--max-generic"),
    ("cl-qr-trials", "experiment cl-qr --trials 0", "--trials"),
    ("formation-strategies", "experiment formation --strategies RAM,NOPE", "--strategies"),
    ("formation-trials", "experiment formation --trials -1", "--trials"),
    ("formation-team-followers", "experiment formation-team --followers 0", "--followers"),
    ("formation-team-distance", "experiment formation-team --distance -1", "--distance"),
    ("formation-team-layout", "experiment formation-team --layout circle", "--layout"),
    # bench
    ("bench-cl-repeats", "bench cl --repeats -1", "--repeats"),
    ("bench-cl-out", "bench cl --out {file}/x", "--out"),
    ("bench-formation-nan", "bench formation --tolerance nan", "--tolerance"),
    ("bench-tracking-ms", "bench tracking --ms 3 0", "--ms"),
    ("bench-multistep-q", "bench multistep --q -1", "--q"),
    ("bench-multistep-type", "bench multistep --ks abc", "--ks"),
    ("bench-runtime-sizes", "bench runtime --sizes 3,x", "--sizes"),
    ("bench-runtime-rate", "bench runtime --realtime-rate nan", "--realtime-rate"),
    ("bench-runtime-scenario", "bench runtime --scenario {missing}.toml", "--scenario"),
    ("bench-profile-seconds", "bench profile --seconds 0", "--seconds"),
    ("bench-profile-perf-timers", "bench profile --perf --timers", "--timers and --perf"),
    ("bench-soak-steps", "bench soak --steps 5", "--steps"),
    # report
    ("report-missing", "report {missing}.mcap", "no file there"),
    ("report-not-mcap", "report {file}", "not an MCAP file"),
    ("report-out-file", "report {mcap} --out {file}", "--out"),
    # replay
    ("replay-missing", "replay {missing}.mcap", "no file there"),
    ("replay-not-mcap", "replay {file}", "not an MCAP file"),
    ("replay-negative-tol", "replay {mcap} --tol -1", "--tol"),
    ("replay-nan-tol", "replay {mcap} --tol nan", "--tol"),
    ("replay-type-tol", "replay {mcap} --tol abc", "--tol"),
    ("replay-endpoint", "replay {mcap} --connect notanendpoint", "--connect"),
    ("replay-negative-lease", "replay {mcap} --lease-ms -5", "--lease-ms"),
    ("replay-log-level", "replay {mcap} --log-level LOUD", "--log-level"),
    ("replay-pace", "replay {mcap} --pace slow", "--pace"),
    ("replay-out-exists", "replay {mcap} --out {dir}", "--out"),
]


def _dataset(folder: Path, odometry: str) -> None:
    """An MR.CLAM-shaped folder: barcodes, a landmark, robot 1's odometry as given, the other
    files only their header (read after robot 1's odometry, so never reached by the case)."""
    folder.mkdir()
    header = "# synthetic\n# MR.CLAM\n# layout\n# only\n"
    for name in validate.MRCLAM_FILES:
        (folder / name).write_text(header)
    (folder / "Barcodes.dat").write_text(header + "1 5\n2 14\n6 41\n")
    (folder / "Landmark_Groundtruth.dat").write_text(header + "6 1.0 2.0 0.01 0.01\n")
    (folder / "Robot1_Odometry.dat").write_text(header + odometry)


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    """The files the cases name, outside the working folder; a port with a listener."""
    base = tmp_path_factory.mktemp("places")
    (base / "file.txt").write_text("not a recording\n")
    (base / "dir").mkdir()
    (base / "dir" / "keep.txt").write_text("mine\n")
    (base / "rec.mcap").write_bytes(validate.MCAP_MAGIC + b"\0" * 64)
    _dataset(base / "data", "100.0 0.1 0.0\n100.5 0.1 0.0\n")
    _dataset(base / "bad", "100.0 0.1 0.0\nthis is garbage\n100.5 0.1 0.0\n")  # line 6
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    yield {
        "file": base / "file.txt",
        "dir": base / "dir",
        "missing": base / "missing",
        "mcap": base / "rec.mcap",
        "data": base / "data",
        "bad": base / "bad",
        "busy": listener.getsockname()[1],
    }
    listener.close()


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")}


@pytest.mark.parametrize("case, line, names", CASES, ids=[c[0] for c in CASES])
def test_a_bad_flag_exits_2_naming_it_before_anything_starts(case, line, names, places, tmp_path):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    argv = [a.format(**places) for a in line.split()]
    before = _snapshot(places["dir"].parent)
    env = dict(os.environ)  # the installed activesense (-P: not the folder it starts in)
    r = subprocess.run(
        [sys.executable, "-P", "-c", HOOKED_CLI, *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
        env=env,
    )
    out = r.stdout + r.stderr
    assert r.returncode == 2, out[-3000:]
    assert names.format(**places) in r.stderr, r.stderr[-3000:]
    assert "Traceback" not in out, out[-3000:]
    assert "SPAWNED" not in r.stderr, r.stderr[-3000:]  # no process started
    assert list(cwd.iterdir()) == []  # no sessions/ or results/ folder
    assert _snapshot(places["dir"].parent) == before  # nothing made or touched beside


def test_every_command_is_in_the_table():
    from activesense.launch_scripts.cli import BENCHES, EXPERIMENTS

    lines = [c[1].split() for c in CASES]
    assert {"run", "report", "replay", "experiment", "bench"} == {a[0] for a in lines}
    assert {a[1] for a in lines if a[0] == "bench"} == set(BENCHES)
    assert {a[1] for a in lines if a[0] == "experiment"} >= set(EXPERIMENTS) - {"tracking-3"}


def test_the_cl_qr_command_names_the_library_s_methods():
    from activesense.experiments.cl_qr import METHODS
    from activesense.launch_scripts.experiments import cl_qr

    assert cl_qr.METHODS == METHODS


def test_the_garbage_line_case_is_the_loader_s_error(places):
    from activesense.datasets import load_mrclam

    with pytest.raises(MrclamFileError) as e:
        load_mrclam(places["bad"])
    assert e.value.line == 6


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "tls/[::1]:7447", "udp/localhost:7447", "quic/router.lan:443",
     "tcp/10.0.0.2:7447#iface=eth0", "unixsock-stream//tmp/zenoh.sock"],
)  # fmt: skip
def test_the_endpoint_forms_zenoh_takes_are_accepted(endpoint):
    assert validate.check_endpoint("--connect", endpoint) == endpoint
