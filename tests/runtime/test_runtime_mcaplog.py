"""MCAP writer: channels on first use, one type per topic, finish() twice, chunks closed by size
and by age that a streaming reader can read back from a file that was never finished, the
visualization channels against their embedded schemas, the scenario metadata record."""

import io
import json
import math

import jsonschema
import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from test_runtime_messages import sensing

from activesense.runtime import messages as m
from activesense.runtime import sessionfile
from activesense.runtime.mcaplog import (
    McapLog,
    SessionLog,
    Visualizer,
    ellipse_points,
    json_schema,
    schema_bytes,
)


def _env(msg, step=0, sender="robot/0", stamp=None):
    payload = m.encode(msg, session="s", step=step, sender=sender, stamp=stamp)
    return m.unpack(payload), payload


def _streamed(data: bytes) -> tuple[list[Message], bool]:
    """Messages a streaming reader gets from ``data`` and whether it hit the end of the data
    before the footer (a file that was never finished)."""
    got = []
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            if isinstance(rec, Message):
                got.append(rec)
    except EndOfFile:
        return got, True
    return got, False


def test_channels_registered_once_and_one_type_per_topic(tmp_path):
    log = McapLog(tmp_path / "a.mcap")
    for k in range(3):
        env, p = _env(m.Command(position=np.array([k, 0.0])), step=k)
        log.write_wire("activesense/s/robot/0/command", env, p, k)
    env, p = _env(sensing(v=np.zeros(1), omega=np.zeros(1), dt=np.ones(1)))
    with pytest.raises(ValueError, match="second type"):
        log.write_wire("activesense/s/robot/0/command", env, p, 9)
    with pytest.raises(ValueError, match="second type"):
        log.write_json("activesense/s/robot/0/command", "foxglove.SceneUpdate", {}, 9)
    log.finish()
    log.finish()  # safe twice
    with pytest.raises(ValueError):
        log.write_wire("activesense/s/robot/0/command", env, p, 10)
    with open(tmp_path / "a.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert [c.topic for c in summary.channels.values()] == ["activesense/s/robot/0/command"]
    assert summary.statistics.message_count == 3
    (schema,) = summary.schemas.values()
    assert schema.name == "activesense.command" and json.loads(schema.data)["title"]


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_a_chunk_is_written_out_once_its_first_message_is_flush_after_old(tmp_path):
    path = tmp_path / "aged.mcap"
    clock = _Clock()
    log = McapLog(path, chunk_size=1 << 30, flush_after=0.5, clock=clock)
    env, p = _env(m.Command(position=np.array([1.0, 2.0])))
    for i in range(5):  # 0.0 .. 0.4 s: all in the open chunk, nothing readable yet
        clock.t = 100.0 + 0.1 * i
        log.write_wire("activesense/s/robot/0/command", env, p, i)
    got, truncated = _streamed(path.read_bytes())
    assert got == [] and truncated
    clock.t = 100.5  # the sixth message finds the chunk 0.5 s old: closed, written
    log.write_wire("activesense/s/robot/0/command", env, p, 5)
    got, truncated = _streamed(path.read_bytes())
    assert [r.log_time for r in got] == list(range(6)) and truncated
    assert all(r.data == p for r in got)
    # without traffic: tick() closes the open chunk once it is old enough, not before
    clock.t = 101.0
    log.write_wire("activesense/s/robot/0/command", env, p, 6)
    log.tick(now=101.4)
    assert len(_streamed(path.read_bytes())[0]) == 6
    log.tick(now=101.5)
    assert len(_streamed(path.read_bytes())[0]) == 7
    assert log.flushes == 2
    log.finish()
    got, truncated = _streamed(path.read_bytes())
    assert len(got) == 7 and not truncated


def _wire_log(path, fast: bool, messages, chunk_size: int):
    clock = _Clock()
    log = McapLog(path, chunk_size=chunk_size, flush_after=1e9, clock=clock)
    assert log._fast is not None  # the installed mcap is laid out as the fast path expects
    if not fast:
        log._fast = None  # mcap's own Writer.add_message for every message
    for i, (topic, env, payload, log_time) in enumerate(messages):
        log.write_wire(topic, env, payload, log_time)
        if i == len(messages) // 2:
            log.flush()  # a chunk closed by age in the middle
    log.finish()
    return path.read_bytes()


@pytest.mark.parametrize("chunk_size", [300, 4096, 1 << 20])
def test_the_fast_message_path_writes_the_file_mcaps_writer_writes(tmp_path, chunk_size):
    """The same bytes as mcap's Writer.add_message (chunks, message indexes, statistics, the
    summary), over several channels, out-of-order log times and chunks closed by size and by
    age."""
    rng = np.random.default_rng(3)
    messages = []
    for k in range(400):
        j = int(rng.integers(0, 5))
        if j < 3:
            msg = m.Command(position=rng.normal(size=2))
            topic = f"activesense/s/robot/{j}/command"
            sender = f"robot/{j}"
        else:
            n = int(rng.integers(1, 6))
            msg = sensing(v=rng.normal(size=n), omega=rng.normal(size=n), dt=np.ones(n))
            topic = f"activesense/s/sim/0/odometry/{j}"
            sender = "sim/0"
        env, payload = _env(msg, step=k, sender=sender, stamp=int(rng.integers(0, 1 << 40)))
        log_time = 10_000 + k * 100 + int(rng.integers(-250, 250))  # not monotonic
        messages.append((topic, env, payload, log_time))
    fast = _wire_log(tmp_path / "fast.mcap", True, messages, chunk_size)
    ref = _wire_log(tmp_path / "ref.mcap", False, messages, chunk_size)
    assert fast == ref
    with open(tmp_path / "fast.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [(c.topic, msg.log_time, msg.data) for _, c, msg in reader.iter_messages()]
    assert summary.statistics.message_count == len(messages)
    assert (chunk_size > 1 << 19) == (summary.statistics.chunk_count == 2)
    assert sorted(got, key=lambda r: r[1]) == sorted(
        ((t, lt, p) for t, _, p, lt in messages), key=lambda r: r[1]
    )


def test_unfinished_file_is_readable_by_a_streaming_reader(tmp_path):
    path = tmp_path / "killed.mcap"
    log = SessionLog(path, chunk_size=4096, flush_after=3600.0)
    rng = np.random.default_rng(0)
    n = 300
    for k in range(n):
        env, p = _env(
            m.Truth(ids=np.arange(3), poses=rng.standard_normal((3, 3)), target=np.zeros(4)),
            step=k,
            sender="sim/0",
        )
        log.record("activesense/s/sim/0/truth", env, p, k + 1)
    # a killed recorder: no finish(), no summary, an open last chunk (the file is unbuffered)
    got, truncated = _streamed(path.read_bytes())
    assert truncated
    wire = [r for r in got if r.channel_id == got[0].channel_id]
    steps = [m.unpack(r.data).step for r in wire]
    assert steps == list(range(len(steps))) and 0 < len(steps) < n  # a prefix, tail lost
    log.finish()
    assert len(_streamed(path.read_bytes())[0]) > len(got)


def _session(tmp_path, live=None):
    """A small synthetic session through SessionLog: 2 robots, a target, 3 steps."""
    path = tmp_path / "v.mcap"
    log = SessionLog(path, scenario_json='{"name": "unit"}', live=live)
    rng = np.random.default_rng(1)
    truths, posts, beliefs, stamps = {}, {}, {}, {}
    for k in range(3):
        t0 = 1_000_000_000 * (k + 1)
        truths[k] = m.Truth(
            ids=np.arange(2), poses=rng.standard_normal((2, 3)), target=rng.standard_normal(4)
        )
        A = rng.standard_normal((6, 6))
        posts[k] = m.Posterior(
            ids=np.arange(2),
            x=rng.standard_normal((2, 3)),
            P=A @ A.T + np.eye(6),
            accepted=0,
            rejected=0,
        )
        B = rng.standard_normal((4, 4))
        beliefs[k] = m.TargetBelief(
            x_post=rng.standard_normal(4),
            P_post=B @ B.T + np.eye(4),
            x_pred=np.zeros(4),
            P_pred=np.eye(4),
            order=np.arange(2),
            cs=np.zeros((2, 2)),
            objective0=1.0,
            max_sweeps=4,
            rtol=0.01,
            ids=np.arange(2),
            x=np.zeros((2, 3)),
            P=np.stack([np.eye(3)] * 2),
        )
        cmd_stamps = [t0 + 7_000_000, t0 + 9_500_000]
        stamps[k] = (t0, max(cmd_stamps))
        seq = [
            ("activesense/s/sim/0/truth", truths[k], "sim/0", t0),
            ("activesense/s/fusion/0/posterior", posts[k], "fusion/0", t0 + 1),
            ("activesense/s/fusion/0/target", beliefs[k], "fusion/0", t0 + 2),
        ] + [
            (f"activesense/s/robot/{i}/command", m.Command(position=[i, k]), f"robot/{i}", st)
            for i, st in enumerate(cmd_stamps)
        ]
        for topic, msg, sender, stamp in seq:
            env, p = _env(msg, step=k, sender=sender, stamp=stamp)
            log.record(topic, env, p, stamp)
    log.finish()
    return path, truths, posts, beliefs, stamps


def _json_messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        out = {}
        for schema, channel, msg in reader.iter_messages():
            if channel.message_encoding == "json":
                out.setdefault(channel.topic, []).append((schema, json.loads(msg.data)))
    return out


def test_every_visualization_message_validates_against_its_embedded_schema(tmp_path):
    path, *_ = _session(tmp_path)
    msgs = _json_messages(path)
    assert {
        "/viz/truth",
        "/viz/robots",
        "/viz/target",
        "/viz/plan",
        "/plot/trace",
        "/plot/error",
        "/plot/latency",
        "/viz/trajectory/robot_0",
        "/viz/trajectory/truth_target",
    } <= set(msgs)
    names = set()
    for objs in msgs.values():
        for schema, obj in objs:
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc["title"] == schema.name
            jsonschema.Draft202012Validator.check_schema(doc)
            jsonschema.validate(obj, doc)
            names.add(schema.name)
    assert {"foxglove.SceneUpdate", "foxglove.PosesInFrame"} <= names
    # the embedded schemas are the vendored official files, byte for byte
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for s in summary.schemas.values():
        if s.name.startswith("foxglove."):
            assert s.data == schema_bytes(s.name)


def test_the_foxglove_schemas_reject_what_foxglove_would_not_read():
    scene = json_schema("foxglove.SceneUpdate")
    assert scene["title"] == "foxglove.SceneUpdate"
    ent = scene["properties"]["entities"]["items"]
    assert {"arrows", "spheres", "lines", "texts", "lifetime"} <= set(ent["required"])
    bad = {"deletions": [], "entities": [{"id": "x", "frame_id": "world"}]}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, scene)
    poses = json_schema("foxglove.PosesInFrame")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(
            {"timestamp": {"sec": -1, "nsec": 0}, "frame_id": "w", "poses": []}, poses
        )
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"step": 1, "other": 2.0}, json_schema("activesense.plot.trace"))


def test_scenes_and_plots_carry_the_messages_numbers(tmp_path):
    path, truths, posts, beliefs, stamps = _session(tmp_path)
    msgs = {t: [o for _, o in v] for t, v in _json_messages(path).items()}
    # plots: one object per step, computed here from the messages themselves
    trace = {o["step"]: o for o in msgs["/plot/trace"]}
    error = {o["step"]: o for o in msgs["/plot/error"]}
    lat = {o["step"]: o for o in msgs["/plot/latency"]}
    assert sorted(trace) == sorted(error) == sorted(lat) == [0, 1, 2]
    for k in range(3):
        P, B = posts[k].P, beliefs[k].P_post
        for i in range(2):
            assert trace[k][f"robot_{i}"] == pytest.approx(
                np.trace(P[3 * i : 3 * i + 2, 3 * i : 3 * i + 2])
            )
            d = np.linalg.norm(posts[k].x[i, :2] - truths[k].poses[i, :2])
            assert error[k][f"robot_{i}"] == pytest.approx(d)
        assert trace[k]["target"] == pytest.approx(B[0, 0] + B[1, 1])
        assert error[k]["target"] == pytest.approx(
            np.linalg.norm(beliefs[k].x_post[:2] - truths[k].target[:2])
        )
        assert trace[k]["robots_mean"] == pytest.approx(
            np.mean([trace[k]["robot_0"], trace[k]["robot_1"]])
        )
        t0, t1 = stamps[k]
        assert lat[k] == {"step": k, "latency_ms": pytest.approx((t1 - t0) / 1e6), "commands": 2}
    # scenes: the truth arrows and the estimates' 3-sigma ellipses of the last step
    last = msgs["/viz/truth"][-1]["entities"]
    arrow = next(e for e in last if e["id"] == "truth/robot_1")["arrows"][0]["pose"]
    x, y, th = truths[2].poses[1]
    assert (arrow["position"]["x"], arrow["position"]["y"]) == pytest.approx((x, y))
    q = arrow["orientation"]
    assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(math.remainder(th, 2 * math.pi))
    rob = next(e for e in msgs["/viz/robots"][-1]["entities"] if e["id"] == "estimate/robot_0")
    pts = np.array([[p["x"], p["y"]] for p in rob["lines"][0]["points"]]) - posts[2].x[0, :2]
    Pinv = np.linalg.inv(posts[2].P[:2, :2])
    assert np.allclose(np.einsum("ni,ij,nj->n", pts, Pinv, pts), 9.0)  # Mahalanobis 3 sigma
    plan = [e for u in msgs["/viz/plan"] for e in u["entities"] if e["id"] == "plan/robot_1"]
    assert plan[-1]["spheres"][0]["pose"]["position"]["x"] == 1.0
    assert plan[-1]["spheres"][0]["pose"]["position"]["y"] == 2.0
    start = plan[-1]["lines"][0]["points"][0]  # from the latest estimate of robot 1
    assert (start["x"], start["y"]) == pytest.approx(tuple(posts[2].x[1, :2]))
    # trajectories: the estimated poses, in order, one message every `every` updates
    traj = msgs["/viz/trajectory/robot_0"]
    assert len(traj) == 1 and len(traj[0]["poses"]) == 1
    assert traj[0]["poses"][0]["position"]["x"] == posts[0].x[0, 0]


def test_trajectory_window_and_rate():
    sent = []
    viz = Visualizer(lambda topic, schema, text, ns: sent.append((topic, json.loads(text))))
    viz.window, viz.every = 4, 3
    for k in range(10):
        viz._trajectory("a", k, float(k), 0.0, 0.5)
    xs = [[p["position"]["x"] for p in o["poses"]] for _, o in sent]
    assert xs == [[0.0], [0.0, 1.0, 2.0, 3.0], [3.0, 4.0, 5.0, 6.0], [6.0, 7.0, 8.0, 9.0]]
    q = sent[0][1]["poses"][0]["orientation"]
    assert (q["z"], q["w"]) == pytest.approx((math.sin(0.25), math.cos(0.25)))


def test_the_scenario_is_a_metadata_record_a_replay_reads_back(tmp_path):
    path, *_ = _session(tmp_path)
    with open(path, "rb") as f:
        (rec,) = list(make_reader(f).iter_metadata())
    assert rec.name == "activesense.scenario" and json.loads(rec.metadata["json"]) == {
        "name": "unit"
    }
    assert sessionfile.scenario_dict(path) == {"name": "unit"}  # the replay's own reader
    with pytest.raises(ValueError):
        SessionLog(tmp_path / "bad.mcap", scenario_json="not json")


def test_a_failing_live_sink_stops_the_live_view_only(tmp_path):
    class Broken:
        closed = False

        def log(self, *a):
            raise OSError("gone")

        def close(self):
            self.closed = True

    path, *_ = _session(tmp_path, live=Broken())
    assert "/viz/truth" in _json_messages(path)


def test_ellipse_is_three_sigma():
    pts = ellipse_points([1.0, 2.0], np.diag([4.0, 1.0]), nsigma=3.0, n=4)
    xy = np.array([[p["x"], p["y"]] for p in pts])
    r = np.hypot(xy[:, 0] - 1.0, xy[:, 1] - 2.0)
    assert np.allclose(sorted(r), [3.0, 3.0, 6.0, 6.0])


def test_errors_wait_for_the_truth_of_their_step():
    """The estimates of step k may arrive before the sim's truth of step k (other links)."""
    sent = []
    viz = Visualizer(lambda topic, schema, text, ns: sent.append((topic, json.loads(text))))
    post = m.Posterior(
        ids=np.array([4]), x=np.array([[1.0, 1.0, 0.0]]), P=np.eye(3), accepted=0, rejected=0
    )
    truth = m.Truth(ids=np.array([4]), poses=np.array([[4.0, 5.0, 0.0]]), target=np.zeros(0))
    for msg, step, sender in ((post, 0, "fusion/0"), (truth, 0, "sim/0"), (truth, 1, "sim/0")):
        viz.feed(_env(msg, step=step, sender=sender)[0], 10)
    assert not [t for t, _ in sent if t.startswith("/plot/")]  # a step of slack: not yet
    viz.feed(_env(truth, step=2, sender="sim/0")[0], 10)
    (err,) = [o for t, o in sent if t == "/plot/error"]
    assert err == {"step": 0, "robot_4": 5.0, "robots_rms": 5.0}
    (tr,) = [o for t, o in sent if t == "/plot/trace"]
    assert tr == {"step": 0, "robot_4": 2.0, "robots_mean": 2.0}
    viz.feed(_env(post, step=0, sender="fusion/0")[0], 11)  # after its step's plots: late
    assert viz.late == 1


class _Ticking:
    """A clock that moves on at each reading (chunks then close by age in mid-batch)."""

    def __init__(self, dt: float):
        self.t, self.dt = 0.0, dt

    def __call__(self) -> float:
        self.t += self.dt
        return self.t


def _rows(n: int, seed: int):
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        j = int(rng.integers(0, 6))
        msg: object
        if j < 3:
            msg, topic, sender = (
                m.Command(position=rng.normal(size=2)),
                f"robot/{j}/command",
                f"robot/{j}",
            )
        elif j < 5:
            msg = m.Truth(ids=np.arange(2), poses=rng.normal(size=(2, 3)), target=np.zeros(4))
            topic, sender = "sim/0/truth", "sim/0"
        else:  # a second type on a topic that carries commands: refused
            msg = sensing(v=np.zeros(1), omega=np.zeros(1), dt=np.ones(1))
            topic, sender = "robot/0/command", "sim/0"
        env, payload = _env(msg, step=k, sender=sender, stamp=int(rng.integers(0, 1 << 40)))
        rows.append((f"activesense/s/{topic}", env, payload, 5_000 + 10 * k))
    return rows


@pytest.mark.parametrize("chunk_size", [500, 1 << 20])
def test_a_batch_writes_the_file_message_by_message_writes(tmp_path, chunk_size):
    """write_wires (the recorder's batches, of 1 to 40 rows) against write_wire row by row,
    over chunks closed by size and by age in the middle of a batch, with refused rows."""
    rows = _rows(600, 5)
    ref = McapLog(tmp_path / "ref.mcap", chunk_size, flush_after=0.3, clock=_Ticking(0.01))
    ref_errors = []
    for row in rows:
        try:
            ref.write_wire(*row)
        except ValueError as exc:
            ref_errors.append((row[3], str(exc)))
    ref.finish()
    log = McapLog(tmp_path / "batch.mcap", chunk_size, flush_after=0.3, clock=_Ticking(0.01))
    errors, written, i = [], [], 0
    sizes = np.random.default_rng(1).integers(1, 41, size=len(rows))
    while i < len(rows):
        batch = rows[i : i + int(sizes[i])]
        written += log.write_wires(batch, lambda row, exc: errors.append((row[3], str(exc))))
        i += len(batch)
    assert log.flushes == ref.flushes > 3
    log.finish()
    assert (tmp_path / "batch.mcap").read_bytes() == (tmp_path / "ref.mcap").read_bytes()
    assert errors == ref_errors and len(errors) > 10 and "second type" in errors[0][1]
    assert len(written) == len(rows) - len(errors) == log.written
    refused = log.write_wires(rows[:3], lambda row, exc: errors.append((row[3], str(exc))))
    assert refused == [] and all("after finish" in e for _, e in errors[-3:])


def test_a_session_log_batch_spools_what_it_draws_as_record_does(tmp_path):
    rows = _rows(300, 7)
    ref = SessionLog(tmp_path / "ref.mcap", chunk_size=2048)
    ref.mcap._clock = _Ticking(0.01)
    ok_ref = []
    for row in rows:
        try:
            ref.record(*row)
            ok_ref.append(row)
        except ValueError:
            pass
    ref._spool.flush()
    spool_ref = ref._spool_path.read_bytes()
    log = SessionLog(tmp_path / "batch.mcap", chunk_size=2048)
    log.mcap._clock = _Ticking(0.01)
    refused = []
    ok = []
    for i in range(0, len(rows), 17):
        ok += log.record_many(rows[i : i + 17], lambda row, exc: refused.append(row))
    log._spool.flush()
    assert log._spool_path.read_bytes() == spool_ref and len(spool_ref) > 0
    assert ok == ok_ref and len(refused) == len(rows) - len(ok) > 0
    ref.finish()
    log.finish()
    assert (tmp_path / "batch.mcap").read_bytes() == (tmp_path / "ref.mcap").read_bytes()
