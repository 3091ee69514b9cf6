"""The recorder's pieces without a session: the scenario it stores, the live view's endpoint
rule, and the live view itself against a WebSocket client speaking the Foxglove protocol."""

import json
import struct
import subprocess
import sys
import time

import jsonschema
import pytest
import websocket

from activesense.runtime import scenario as scmod
from activesense.runtime.live import LiveView, parse_endpoint
from activesense.runtime.mcaplog import json_schema, schema_bytes
from activesense.runtime.process import ProcessConfig
from activesense.runtime.recorder import scenario_text

#: the Foxglove WebSocket protocol (foxglove.websocket.v1); foxglove-sdk 0.30 accepts it only
#: under its new name foxglove.sdk.v1 (same messages), so a client offers both
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def test_scenario_text_is_the_launchers_json_verbatim_or_the_toml_as_json(tmp_path):
    scn = scmod.load("default")
    path = scmod.save_json(scn, tmp_path / "scenario.json")
    text = scenario_text(ProcessConfig(scenario=str(path), session="s"), scn)
    assert text == path.read_text()
    toml = scmod.scenario_dir() / "default.toml"
    text = scenario_text(ProcessConfig(scenario=str(toml), session="s"), scmod.load(toml))
    assert scmod.from_dict(json.loads(text)) == scmod.load(toml)


@pytest.mark.parametrize(
    "text, want",
    [
        ("127.0.0.1:8765", ("127.0.0.1", 8765)),
        ("localhost:0", ("localhost", 0)),
        ("[::1]:9000", ("::1", 9000)),
        ("127.0.0.2:1", ("127.0.0.2", 1)),
    ],
)
def test_live_endpoint_on_loopback(text, want):
    assert parse_endpoint(text) == want


@pytest.mark.parametrize(
    "text",
    [
        "0.0.0.0:8765",
        "10.0.0.2:8765",
        "example.org:80",
        "8765",
        "127.0.0.1:x",
        "127.0.0.1:70000",
        ":8765",
    ],
)
def test_live_endpoint_refused_off_loopback_or_malformed(text):
    with pytest.raises(ValueError, match="live endpoint"):
        parse_endpoint(text)


def _recv_json(ws, op: str, deadline: float) -> dict:
    while time.monotonic() < deadline:
        opcode, data = ws.recv_data()
        if opcode == websocket.ABNF.OPCODE_TEXT:
            doc = json.loads(data)
            if doc.get("op") == op:
                return doc
    raise TimeoutError(op)


def test_live_view_advertises_the_channels_and_sends_their_messages():
    live = LiveView("127.0.0.1", 0)  # any free port
    try:
        scene = b'{"deletions":[],"entities":[]}'
        live.log("/viz/truth", "foxglove.SceneUpdate", scene, 5)
        ws = websocket.create_connection(
            f"ws://127.0.0.1:{live.port}", subprotocols=SUBPROTOCOLS, timeout=10
        )
        try:
            assert ws.subprotocol in SUBPROTOCOLS
            deadline = time.monotonic() + 10
            _recv_json(ws, "serverInfo", deadline)
            (ch,) = _recv_json(ws, "advertise", deadline)["channels"]
            assert (ch["topic"], ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
                "/viz/truth",
                "json",
                "foxglove.SceneUpdate",
                "jsonschema",
            )
            assert ch["schema"].encode() == schema_bytes("foxglove.SceneUpdate")
            ws.send(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": ch["id"]}]})
            )
            # the subscription takes effect asynchronously: log until a message arrives
            ws.settimeout(0.2)
            got = None
            for n in range(100):
                live.log("/viz/truth", "foxglove.SceneUpdate", scene, 1_000 + n)
                try:
                    opcode, data = ws.recv_data()
                except websocket.WebSocketTimeoutException:
                    continue
                if opcode == websocket.ABNF.OPCODE_BINARY:
                    got = data
                    break
            assert got is not None, "no message data after subscribing"
            assert got[0] == 0x01  # message data
            sub, t = struct.unpack_from("<IQ", got, 1)
            assert sub == 3 and t >= 1_000
            assert got[13:] == scene
            jsonschema.validate(json.loads(got[13:]), json_schema("foxglove.SceneUpdate"))
        finally:
            ws.close()
    finally:
        live.close()
        live.close()  # safe twice


def test_the_recorder_loads_foxglove_only_for_the_live_view():
    code = (
        "import sys, activesense.runtime.recorder, activesense.runtime.mcaplog; "
        "print(sorted(n for n in sys.modules if n.split('.')[0] == 'foxglove'))"
    )
    r = subprocess.run(
        [sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
