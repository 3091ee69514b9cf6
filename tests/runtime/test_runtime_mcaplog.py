"""MCAP writer: channels on first use, one type per topic, finish() twice, small chunks that a
streaming reader can read back even from a file that was never finished."""

import io
import json

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from activesense.runtime import messages as m
from activesense.runtime.mcaplog import McapLog, SessionLog, ellipse_points


def _env(msg, step=0, sender="robot/0"):
    payload = m.encode(msg, session="s", step=step, sender=sender)
    return m.unpack(payload), payload


def test_channels_registered_once_and_one_type_per_topic(tmp_path):
    log = McapLog(tmp_path / "a.mcap")
    for k in range(3):
        env, p = _env(m.Command(position=np.array([k, 0.0])), step=k)
        log.write_wire("activesense/s/robot/0/command", env, p, k)
    env, p = _env(m.Odometry(v=np.zeros(1), omega=np.zeros(1), dt=np.ones(1)))
    with pytest.raises(ValueError, match="second type"):
        log.write_wire("activesense/s/robot/0/command", env, p, 9)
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


def test_unfinished_file_is_readable_by_a_streaming_reader(tmp_path):
    path = tmp_path / "killed.mcap"
    log = SessionLog(path, chunk_size=4096)
    rng = np.random.default_rng(0)
    n = 300
    for k in range(n):
        env, p = _env(
            m.Truth(ids=np.arange(3), poses=rng.standard_normal((3, 3)), target=np.zeros(4)),
            step=k,
            sender="sim/0",
        )
        log.record("activesense/s/sim/0/truth", env, p, k + 1)
    log.mcap._f.flush()  # a killed recorder: no finish(), no summary, an open last chunk
    data = path.read_bytes()
    got = 0
    with pytest.raises(EndOfFile):  # the file ends inside its open chunk: readable up to it
        for rec in StreamReader(io.BytesIO(data)).records:
            got += isinstance(rec, Message)
    assert 0 < got < n * 7  # every message of the closed chunks, the open one lost
    log.finish()


def test_session_log_writes_foxglove_channels(tmp_path):
    path = tmp_path / "v.mcap"
    log = SessionLog(path)
    env, p = _env(
        m.Posterior(ids=np.arange(2), x=np.zeros((2, 3)), P=np.eye(6), accepted=0, rejected=0),
        sender="fusion/0",
    )
    log.record("activesense/s/fusion/0/posterior", env, p, 5)
    log.finish()
    with open(path, "rb") as f:
        topics = {
            c.topic: c.message_encoding for c in make_reader(f).get_summary().channels.values()
        }
    assert topics["/viz/robots"] == "json"
    assert topics["/viz/trajectory/robot_0"] == "json"
    assert topics["activesense/s/fusion/0/posterior"] == "msgpack"


def test_ellipse_is_three_sigma():
    pts = ellipse_points([1.0, 2.0], np.diag([4.0, 1.0]), nsigma=3.0, n=4)
    xy = np.array([[p["x"], p["y"]] for p in pts])
    r = np.hypot(xy[:, 0] - 1.0, xy[:, 1] - 2.0)
    assert np.allclose(sorted(r), [3.0, 3.0, 6.0, 6.0])
