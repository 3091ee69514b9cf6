"""Session folders are made exclusively: two launchers started at the same instant get two
folders (each its own session, recording and checkpoint); ``--overwrite`` replaces what an
earlier session left in a folder; the progress bar's ETA does not count the start-up; a
recording cut at half its bytes is reported as truncated (its steps, and what is missing)."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from sessiontools import run_cli

from activesense.launch_scripts import validate
from activesense.runtime import checkpoint as ck
from activesense.runtime import messages as m

STEPS, RATE = 30, 10.0
#: the fusion center's estimate streams
ESTIMATES = ("fusion/0/posterior", "fusion/0/target")

pytestmark = pytest.mark.slow

#: one draw of the progress bar: step, total, elapsed (s), eta (s or ?)
BAR = re.compile(r"session \[[#.]+\] (\d+)/(\d+)\s+([\d.]+)s eta\s+([\d.]+s|\?)")


def _launch(cwd: Path) -> subprocess.Popen:
    """``activesense run`` without --out (the default folder), with its table and bar."""
    return subprocess.Popen(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli",
         "run", "default", "--steps", str(STEPS),
         "--rate", str(RATE)],
        cwd=cwd,
        env=dict(os.environ),  # the installed activesense (-P: not the folder it starts in)
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip


@pytest.fixture(scope="module")
def two_at_once(tmp_path_factory):
    """Two launchers started back to back in the same folder, as the issue saw them."""
    cwd = tmp_path_factory.mktemp("two")
    procs = [_launch(cwd), _launch(cwd)]
    outs = []
    for p in procs:
        try:
            out, err = p.communicate(timeout=300)
        finally:
            if p.poll() is None:
                p.kill()
        outs.append((p.returncode, out, err))
    return cwd, outs


def _session_id(mcap: Path) -> str:
    """The session id of a recording, from its first wire channel's topic."""
    with open(mcap, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, Channel) and rec.topic.startswith("activesense/"):
                return rec.topic.split("/")[1]
    raise AssertionError(f"no wire channel in {mcap}")


def test_two_launchers_at_once_get_two_folders(two_at_once):
    cwd, outs = two_at_once
    for rc, _, err in outs:
        assert rc == 0, err[-3000:]
        assert "respawned" not in err and "no summary" not in err
    folders = sorted((cwd / "sessions").iterdir())
    assert len(folders) == 2, folders
    sids = []
    for d in folders:
        sid = _session_id(d / "session.mcap")
        assert d.name.startswith("default-") and d.name.endswith(f"-{sid}"), (d.name, sid)
        summ = json.loads((d / "summary.json").read_text())
        assert summ["steps"] == STEPS and summ["exit"] == 0
        assert "restarted from the checkpoint" not in (d / "logs" / "fusion.log").read_text()
        step, _, _ = ck.read(d / "checkpoint" / "fusion.ckpt", sid)  # its own session's
        assert step == STEPS - 1
        sids.append(sid)
    assert sids[0] != sids[1]
    printed = sorted(re.search(r"wrote (\S+)/session\.mcap", out).group(1) for _, out, _ in outs)
    assert [Path(p).name for p in printed] == [d.name for d in folders]  # each said its own


def test_the_eta_does_not_count_the_start_up(two_at_once):
    _, outs = two_at_once
    checked = 0
    for _, _, err in outs:
        draws = [(int(i), int(n), float(t), e) for i, n, t, e in BAR.findall(err)]
        assert draws and draws[-1][0] == draws[-1][1] == STEPS, err[-2000:]
        end = draws[-1][2]
        first = next(t for i, _, t, _ in draws if i >= 1)
        # there was a start-up before the first step (the zygote's imports and warm-up, the
        # processes' sessions): about a second, several before the processes were forked
        assert first > 0.3
        for i, n, t, eta in draws:
            if 3 <= i < n:  # the true time left is end - t; with the start-up it was ~10x
                assert float(eta.rstrip("s")) <= 2.0 * (end - t) + 1.5, (i, t, eta, end)
                checked += 1
    assert checked >= 4


def test_an_existing_out_is_replaced_only_with_overwrite(two_at_once, tmp_path):
    cwd, _ = two_at_once
    old = sorted((cwd / "sessions").iterdir())[0]
    folder = tmp_path / "reused"
    (folder / "checkpoint").mkdir(parents=True)
    for name in ("checkpoint/fusion.ckpt", "summary.json", "session.mcap"):
        (folder / name).write_bytes((old / name).read_bytes())  # another session's
    (folder / "logs").mkdir()
    (folder / "logs" / "fusion.log").write_text("STALE line of another session\n")
    (folder / "notes.txt").write_text("mine\n")
    (folder / "membership.json").write_text('[{"robot": 1, "event": "left", "step": 3}]')

    r = run_cli("run", "default", "--steps", 5, "--out", folder, "--quiet")
    assert r.returncode == 2 and "--out" in r.stderr and "--overwrite" in r.stderr
    assert (folder / "logs" / "fusion.log").read_text().startswith("STALE")  # untouched

    r = run_cli("run", "default", "--steps", 5, "--out", folder, "--quiet", "--overwrite")
    assert r.returncode == 0, r.stderr[-3000:]
    assert (folder / "notes.txt").read_text() == "mine\n"  # not ours: kept
    assert "STALE" not in (folder / "logs" / "fusion.log").read_text()
    summ = json.loads((folder / "summary.json").read_text())
    assert summ["steps"] == 5 and "membership" not in summ  # no robot of it left
    new_sid = _session_id(folder / "session.mcap")
    assert new_sid != _session_id(old / "session.mcap")
    step, _, _ = ck.read(folder / "checkpoint" / "fusion.ckpt", new_sid)
    assert step == 4  # its own checkpoint, not the other session's (step 29)
    with pytest.raises(ck.CheckpointError):  # and the other session's is not in it
        ck.read(folder / "checkpoint" / "fusion.ckpt", _session_id(old / "session.mcap"))


def _estimate_steps(path: Path) -> set[int]:
    """Steps with a fusion estimate (joint posterior or target belief) in a (possibly cut)
    recording, read here with the mcap stream reader up to where it stops."""
    channels: dict = {}
    steps: set[int] = set()
    records = StreamReader(open(path, "rb")).records
    while True:
        try:
            rec = next(records)
        except (StopIteration, McapError, ValueError, struct.error, zstandard.ZstdError):
            return steps
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message) and channels[rec.channel_id].endswith(ESTIMATES):
            steps.add(m.unpack(rec.data).step)


def _offset_after_step(path: Path, step: int) -> int:
    """The file offset right after the chunk that holds an estimate of ``step``."""
    channels = {}
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message) and channels[rec.channel_id].endswith(ESTIMATES):
                if m.unpack(rec.data).step >= step:
                    return f.tell()
    raise AssertionError(f"no estimate of step {step} in {path}")


def test_a_recording_cut_at_half_is_reported_as_truncated(two_at_once, tmp_path):
    cwd, _ = two_at_once
    whole = sorted((cwd / "sessions").iterdir())[0] / "session.mcap"
    data = whole.read_bytes()
    half = tmp_path / "cut" / "session.mcap"
    half.parent.mkdir()
    # cut inside the record after the chunk that holds the estimates of step STEPS // 2 (the
    # file's second half is mostly the visualization, drawn when the file was finished)
    half.write_bytes(data[: _offset_after_step(whole, STEPS // 2) + 10])
    have = _estimate_steps(half)
    assert 0 < len(have) < STEPS and have == set(range(len(have)))

    r = run_cli("report", half, "--out", tmp_path / "rep", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"TRUNCATED: {len(have)} of its {STEPS} steps" in r.stderr, r.stderr
    res = json.loads(r.stdout)
    cut = res["truncated"]
    assert cut["steps"] == len(have) and cut["expected_steps"] == STEPS
    assert cut["missing_steps"] == f"{len(have)}-{STEPS - 1}"
    assert any("statistics" in w for w in cut["missing"])
    title = re.search(r"<title>(.*)</title>", (tmp_path / "rep" / "index.html").read_text())
    assert f"TRUNCATED: {len(have)} of its {STEPS} steps" in title.group(1)

    r = run_cli("report", whole, "--out", tmp_path / "whole", "--json")
    assert r.returncode == 0 and "truncated" not in json.loads(r.stdout)
    assert "TRUNCATED" not in r.stderr
    assert _estimate_steps(whole) == set(range(STEPS))


def _make(args):
    parent, stem, out, barrier = args
    barrier.wait()
    try:
        return str(validate.session_dir(out, parent, stem))
    except validate.FlagError as exc:
        return f"refused: {exc}"


def test_session_folders_are_made_exclusively_by_racing_processes(tmp_path):
    n = 6
    with mp.Manager() as mgr, mp.get_context("fork").Pool(n) as pool:
        barrier = mgr.Barrier(n)
        got = pool.map(_make, [(tmp_path / "s", "same-stem", None, barrier)] * n)
        assert len(set(got)) == n and all(Path(p).is_dir() for p in got), got
        assert sorted(Path(p).name for p in got) == sorted(
            ["same-stem"] + [f"same-stem-{i}" for i in range(2, n + 1)]
        )
        barrier = mgr.Barrier(n)
        got = pool.map(_make, [(None, "", tmp_path / "one", barrier)] * n)
    made = [g for g in got if not g.startswith("refused")]
    assert made == [str(tmp_path / "one")], got  # one made it, the others were told
    assert all("--out" in g for g in got if g.startswith("refused"))
