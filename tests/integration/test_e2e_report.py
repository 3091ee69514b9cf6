"""`activesense report` on a real session: its numbers against the recording, and its page as
headless Chromium draws it (every figure loaded, the figures' colours where the images are)."""

import csv
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from sessiontools import run_cli

from activesense.runtime.summary import by_type, read, summarize

STEPS = 20
CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
)
FIGURES = ["trajectories.png", "covariance.png", "error.png", "sweeps.png", "latency.png"]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "s"
    r = run_cli("run", "default", "--steps", STEPS, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    return out / "session.mcap"


@pytest.fixture(scope="module")
def report(session):
    """The report in its default folder (report/ beside the recording), with progress."""
    r = run_cli("report", session)
    assert r.returncode == 0, r.stderr[-3000:]
    return session.parent / "report", r


def _column(rows, name):
    return np.array([float(r[name]) if r[name] != "" else np.nan for r in rows])


def test_report_files_and_numbers_match_the_recording(session, report):
    out, r = report
    assert "report [" in r.stderr and f"{len(FIGURES)}/{len(FIGURES)}" in r.stderr  # progress
    assert "target RMSE (m)" in r.stdout
    for name in FIGURES + ["timeseries.csv", "sweeps.csv", "latency.csv", "report.json"]:
        assert (out / name).stat().st_size > 0, name
    js = json.loads((out / "report.json").read_text())
    assert js["figures"] == FIGURES
    summary = summarize(session)
    assert js["summary"]["steps"] == summary["steps"] == STEPS

    with open(out / "timeseries.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == list(range(STEPS))
    # the errors, recomputed here from the wire messages, and the summary's RMSEs
    t = by_type(read(session, viz=False)["wire"])
    for k in (0, STEPS // 2, STEPS - 1):
        bel = t["target_belief"][("fusion/0", k)][0].msg
        tru = t["truth"][("sim/0", k)][0].msg
        row = rows[k]
        assert float(row["target_est_x"]) == pytest.approx(bel.x_post[0], abs=1e-12)
        assert float(row["target_true_y"]) == pytest.approx(tru.target[1], abs=1e-12)
        err = np.hypot(*(bel.x_post[:2] - tru.target[:2]))
        assert float(row["target_err"]) == pytest.approx(err, rel=1e-12)
        assert float(row["target_trace"]) == pytest.approx(np.trace(bel.P_post[:2, :2]), rel=1e-12)
    rmse = np.sqrt(np.mean(_column(rows, "target_err") ** 2))
    assert rmse == pytest.approx(summary["target_rmse"], rel=1e-9)
    for i, v in summary["cl_rmse"].items():
        assert np.sqrt(np.mean(_column(rows, f"robot{i}_err") ** 2)) == pytest.approx(v, rel=1e-9)

    stats = {s: e[0].msg for (s, _), e in t["stats"].items()}
    with open(out / "sweeps.csv") as f:
        sweeps = [int(r["sweeps"]) for r in csv.DictReader(f)]
    assert sweeps == stats["fusion/0"].sweeps.tolist() and len(sweeps) == STEPS
    with open(out / "latency.csv") as f:
        lat = [float(r["latency_ms"]) for r in csv.DictReader(f)]
    np.testing.assert_allclose(lat, stats["sim/0"].latency_ns / 1e6, rtol=1e-12)


def test_report_quiet_json_and_bad_input(session, tmp_path):
    r = run_cli("report", session, "-o", tmp_path / "q", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "report [" not in r.stderr
    assert json.loads(r.stdout)["figures"] == FIGURES
    r = run_cli("report", session, "-o", tmp_path / "q2", "--quiet")
    assert r.returncode == 0 and r.stdout == "" and "report [" not in r.stderr
    assert (tmp_path / "q2" / "index.html").exists()
    r = run_cli("report", tmp_path / "nothing.mcap", "--quiet")
    assert r.returncode == 2 and "no file" in r.stderr


def test_report_reads_the_wire_channels_only(session, report, tmp_path):
    """The same report from a copy of the recording without its visualization channels."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    bare = tmp_path / "bare" / "session.mcap"
    bare.parent.mkdir()
    shutil.copy(session.parent / "scenario.json", bare.parent)
    dropped = 0
    with open(session, "rb") as f, open(bare, "wb") as g:
        w = Writer(g)
        w.start(profile="", library="test")
        schemas, channels = {}, {}
        for schema, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            if ch.message_encoding != "msgpack":
                dropped += 1
                continue
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if ch.id not in channels:
                channels[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, schemas[schema.id], ch.metadata
                )
            w.add_message(channels[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    assert dropped > 0
    r = run_cli("report", bare, "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    out, _ = report
    for name in ("timeseries.csv", "sweeps.csv", "latency.csv"):
        assert (bare.parent / "report" / name).read_text() == (out / name).read_text(), name


def _chromium(page: Path, tmp: Path, shot: Path | None, size=(1280, 2600)) -> str:
    assert CHROMIUM is not None  # the test skips without it
    argv = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--hide-scrollbars",
        "--force-device-scale-factor=1",
        f"--user-data-dir={tmp / 'chromium-profile'}",
        f"--window-size={size[0]},{size[1]}",
    ]
    argv += [f"--screenshot={shot}"] if shot else ["--virtual-time-budget=5000", "--dump-dom"]
    r = subprocess.run(
        argv + [page.resolve().as_uri()], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def _body_attrs(dom: str) -> dict:
    import html
    import re

    found = re.search(r"<body([^>]*)>", dom)
    assert found is not None, dom[:2000]
    body = found.group(1)
    return {k: html.unescape(v) for k, v in re.findall(r'([\w-]+)="([^"]*)"', body)}


def _near(px: np.ndarray, hex_color: str, tol: int = 40) -> int:
    rgb = np.array([int(hex_color[i : i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(px[..., :3].astype(int) - rgb).max(axis=-1) < tol).sum())


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
def test_report_page_renders_in_headless_chromium(report, tmp_path):
    from PIL import Image

    from activesense.launch_scripts.report import ROBOT_COLORS, TARGET_COLOR

    out, _ = report
    attrs = _body_attrs(_chromium(out / "index.html", tmp_path, None))
    assert attrs["data-images"] == attrs["data-images-loaded"] == str(len(FIGURES))
    boxes = {b[0]: b[1:] for b in json.loads(attrs["data-image-boxes"])}
    assert list(boxes) == FIGURES

    shot = tmp_path / "shot.png"
    _chromium(out / "index.html", tmp_path, shot)
    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[:2] == (2600, 1280)
    white = (img > 245).all(axis=-1)
    assert 0.05 < 1 - white.mean() < 0.9  # neither blank nor a wall of colour
    want = {  # colours each figure draws with (robots 0-2, the target)
        "trajectories.png": [*ROBOT_COLORS[:3], TARGET_COLOR],
        "covariance.png": [*ROBOT_COLORS[:3], TARGET_COLOR],
        "error.png": [*ROBOT_COLORS[:3], TARGET_COLOR],
        "sweeps.png": [ROBOT_COLORS[0]],
        "latency.png": [ROBOT_COLORS[1]],
    }
    for name, (x, y, w, h) in boxes.items():
        assert w > 300 and h > 200, (name, w, h)
        crop = img[int(y) : int(y + h), int(x) : int(x + w)]
        assert crop.shape[0] > 200, f"{name} is off the screenshot"
        for color in want[name]:
            assert _near(crop, color) > 50, f"{name}: no {color} pixels where the image is"
    # outside the figures (left of the trajectories, the summary column): no figure colour
    x, y, w, h = boxes["trajectories.png"]
    side = img[int(y) : int(y + h), : int(x) - 10]
    assert _near(side, TARGET_COLOR) < 20

    # the check fails when a figure is missing
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    (broken / "error.png").unlink()
    attrs = _body_attrs(_chromium(broken / "index.html", tmp_path, None))
    assert attrs["data-images"] == str(len(FIGURES))
    assert attrs["data-images-loaded"] == str(len(FIGURES) - 1)
