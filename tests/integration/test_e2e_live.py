"""`activesense run --live PORT`: the recorder serves the session live over the Foxglove
WebSocket protocol; a client connecting mid-session gets the channel advertisements and the
messages of a SceneUpdate channel, valid against the schema advertised with it."""

from __future__ import annotations

import json
import signal
import struct
import time

import jsonschema
import pytest
import websocket
from sessiontools import popen_cli

from activesense.runtime import bus
from activesense.runtime import scenario as scmod

#: the Foxglove WebSocket protocol (foxglove.websocket.v1); foxglove-sdk 0.30 accepts it only
#: under its new name foxglove.sdk.v1 (same messages), so the client offers both
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]

pytestmark = pytest.mark.slow


def advertised(channels: dict[int, dict]) -> set[str]:
    return {c["topic"] for c in channels.values()}


def _connect(port: int, launcher, deadline: float) -> websocket.WebSocket:
    """Connect once the recorder listens (refused until then)."""
    while time.monotonic() < deadline:
        assert launcher.poll() is None, launcher.communicate()
        try:
            return websocket.create_connection(
                f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, timeout=5
            )
        except (ConnectionRefusedError, websocket.WebSocketException):
            time.sleep(0.1)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def expected_channels(scn) -> set[str]:
    """The visualization channels a session of ``scn`` advertises (as its MCAP holds them,
    cf. sessiontools.check_mcap), each on its first message."""
    viz = {"/viz/truth", "/viz/robots", "/viz/plan", "/plot/trace", "/plot/error"}
    viz |= {f"/viz/trajectory/robot_{i}" for i in scn.robot_ids}
    if scn.target.enabled:
        viz |= {"/viz/target", "/viz/trajectory/target"}
    return viz


def test_a_client_gets_the_scene_live(tmp_path):
    want = expected_channels(scmod.load("default"))
    port = bus.free_port()
    out = tmp_path / "s"
    # paced at 20 Hz and far longer than the test: it is stopped below
    launcher = popen_cli(
        "run", "default", "--steps", 2000, "--rate", 20, "--live", port, "--out", out, "--quiet"
    )
    channels: dict[int, dict] = {}
    got: dict[int, bytes] = {}
    try:
        deadline = time.monotonic() + 240
        ws = _connect(port, launcher, deadline)
        try:
            assert ws.subprotocol in SUBPROTOCOLS
            subscribed: set[int] = set()
            server_info = None
            # until every channel is advertised (each is on its first message, so a data
            # message can come before the last advertisement) and a scene has come
            while time.monotonic() < deadline and not (got and want <= advertised(channels)):
                try:
                    opcode, data = ws.recv_data()
                except websocket.WebSocketTimeoutException:  # the session is still starting
                    assert launcher.poll() is None, launcher.communicate()
                    continue
                if opcode == websocket.ABNF.OPCODE_TEXT:
                    doc = json.loads(data)
                    if doc["op"] == "serverInfo":
                        server_info = doc
                    elif doc["op"] == "advertise":
                        new = [c for c in doc["channels"] if c["id"] not in channels]
                        channels.update({c["id"]: c for c in new})
                        subs = [
                            {"id": c["id"], "channelId": c["id"]}
                            for c in new
                            if c["schemaName"] == "foxglove.SceneUpdate"
                        ]
                        if subs:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                            subscribed |= {s["id"] for s in subs}
                elif opcode == websocket.ABNF.OPCODE_BINARY and data[0] == 0x01:
                    sub, _ = struct.unpack_from("<IQ", data, 1)
                    assert sub in subscribed
                    got[sub] = data[13:]
        finally:
            ws.close()
        assert launcher.poll() is None  # all of this during the session
    finally:
        launcher.send_signal(signal.SIGINT)
        launcher.communicate(timeout=120)
    assert server_info is not None
    topics = {c["topic"]: c for c in channels.values()}
    assert want <= set(topics), sorted(want - set(topics))
    assert all(
        c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema" for c in topics.values()
    )
    assert not any(t.startswith("activesense/") for t in topics)  # visualization only
    ((sub, payload),) = list(got.items())[:1]
    ch = channels[sub]
    schema = json.loads(ch["schema"])
    assert schema["title"] == ch["schemaName"] == "foxglove.SceneUpdate"
    jsonschema.validate(json.loads(payload), schema)
    assert json.loads(payload)["entities"]  # a scene with something in it
    # the same session was recorded (stopped by Ctrl-C: the file is finished)
    assert (out / "session.mcap").stat().st_size > 0
