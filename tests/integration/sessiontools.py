"""Helpers of the process tests: run the real command, find and check child processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=kw.pop("cwd", ROOT),
        **kw,
    )


def popen_cli(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-P", "-m", "activesense.launch_scripts.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        **kw,
    )


def children_of(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(d))
    return out


def alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def check_mcap(path: Path, scn, recorder: bool = True) -> dict:
    """Read a session.mcap back and check it against its scenario; returns the by-type index.

    Every channel present, one message per robot per step where expected, schemas valid
    (JSON schema documents; the Foxglove messages validate against theirs).
    """
    import json

    try:  # not a declared test dependency: without it, the schemas are checked by hand
        import jsonschema
    except ImportError:  # pragma: no cover
        jsonschema = None
    from mcap.reader import make_reader

    from activesense.roles.params import RingParams
    from activesense.runtime.summary import by_type, read

    rec = read(path)
    topics = rec["channels"]
    wire = {t.split("/", 2)[2]: enc for t, enc in topics.items() if t.startswith("activesense/")}
    ids = scn.robot_ids
    want = {"sim/0/truth", "fusion/0/posterior", "sim/0/stats", "fusion/0/stats"}
    # what the robots take from the fusion center: the belief with the poses, or the poses
    want.add("fusion/0/target" if scn.target.enabled else "fusion/0/poses")
    if recorder:
        want.add("recorder/0/stats")
    for i in ids:
        want |= {
            f"hw/{i}/sensing",
            f"robot/{i}/report",
            f"robot/{i}/command",
            f"robot/{i}/stats",
        }
    ring = list(RingParams.from_scenario(scn).members)
    if len(ring) > 1:  # turns addressed to the next robot; the final one to all
        want |= {f"robot/{j}/turn-{ring[t + 1]}" for t, j in enumerate(ring[:-1])}
        want.add(f"robot/{ring[-1]}/proposal")
    missing = want - set(wire)
    assert not missing, f"missing channels {sorted(missing)}"
    assert all(enc == "msgpack" for enc, _ in wire.values())
    viz = {"/viz/truth", "/viz/robots", "/viz/plan", "/plot/trace", "/plot/error"}
    viz |= {f"/viz/trajectory/robot_{i}" for i in ids}
    if scn.target.enabled:
        viz |= {"/viz/target", "/viz/trajectory/target"}
    assert viz <= set(topics), f"missing viz channels {sorted(viz - set(topics))}"

    # schemas: every one a valid JSON schema; Foxglove messages validate against theirs
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, path
    schemas = {s.id: s for s in summary.schemas.values()}
    for s in schemas.values():
        assert s.encoding == "jsonschema"
        doc = json.loads(s.data)
        assert doc["type"] == "object" and doc["properties"] and doc["title"] == s.name
        if jsonschema is not None:
            jsonschema.Draft202012Validator.check_schema(doc)
    by_name = {s.name: json.loads(s.data) for s in schemas.values()}
    for topic, objs in rec["json"].items():
        schema = by_name[topics[topic][1]]
        for obj in objs[:: max(1, len(objs) // 5)]:
            if jsonschema is not None:
                jsonschema.validate(obj, schema)
            else:
                assert set(schema["required"]) <= set(obj)

    # one message per robot per step where expected
    t = by_type(rec["wire"])
    count: dict = {}
    for topic, env in rec["wire"]:
        key = (topic.split("/", 2)[2], env.step)
        count[key] = count.get(key, 0) + 1
    K = scn.steps
    for k in range(K):
        for i in ids:
            for stream in (
                f"hw/{i}/sensing",
                f"robot/{i}/report",
                f"robot/{i}/command",
            ):
                n = count.get((stream, k), 0)
                assert n == 1, f"{stream} at step {k}: {n} messages"
    for typ in ["posterior", "target_belief" if scn.target.enabled else "robot_poses"]:
        for k in range(K):
            assert len(t[typ][("fusion/0", k)]) == 1, (typ, k)
    assert len(t["truth"]) == K + 1
    assert {s for s, _ in t["stats"]} == {f"robot/{i}" for i in ids} | {"sim/0", "fusion/0"} | (
        {"recorder/0"} if recorder else set()
    )
    return t


def kill_stray_children():
    """A fixture body: after the test, SIGKILL every child of this process it left behind."""
    before = set(children_of(os.getpid()))
    yield
    for pid in set(children_of(os.getpid())) - before:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
