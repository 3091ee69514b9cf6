"""The fusion center's view of who is up (``Fusion.present``): kept between changes of
liveliness, made again after each, with every departure and arrival logged once."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace
from typing import Any

from activesense.fusion import center
from activesense.runtime import keys
from activesense.runtime import messages as m


def _fusion(tmp_path) -> center.Fusion:
    ctx: Any = SimpleNamespace(  # what Fusion reads of a Context
        scn=SimpleNamespace(robot_ids=[0, 1, 2]),
        cfg=SimpleNamespace(session="s", out=str(tmp_path)),
        codec=m.Codec("s", "fusion/0"),
        log=logging.getLogger("test.fusion"),
    )
    return center.Fusion(ctx)


def test_present_follows_every_change_and_is_kept_between_them(tmp_path):
    fu = _fusion(tmp_path)
    made = []
    robots_of = fu._robots_of
    fu._robots_of = lambda up: made.append(1) or robots_of(up)  # counts the sets made
    changes = [
        (0, keys.alive("s", "robot", 0, "a"), True),
        (0, keys.alive("s", "robot", 1, "b"), True),
        (0, keys.alive("s", "sim", 0, "c"), True),  # not a robot: the same robots
        (3, keys.alive("s", "robot", 2, "d"), True),
        (5, keys.alive("s", "robot", 1, "b"), False),  # robot 1 leaves
        (7, keys.alive("s", "robot", 1, "e"), True),  # and comes back
        (9, keys.alive("s", "robot", 7, "f"), True),  # not of this session's robots
    ]
    for k, key, up in changes:
        fu.alive._box.put((key, up))
        first = fu.present(k)
        want = {int(i) for (r, i), ins in fu.alive.members.items() if r == "robot" and ins}
        assert first == want & {0, 1, 2}, (key, up)
        n = len(made)
        for _ in range(4):  # the step's other waits: the same set, nothing made again
            assert fu.present(k) is first
        assert len(made) == n
    events = [(e["robot"], e["event"], e["step"]) for e in fu.events]
    assert events == [(2, "joined", 3), (1, "left", 5), (1, "joined", 7)]
    assert json.loads((tmp_path / center.MEMBERSHIP).read_text()) == fu.events
    fu.up_robots = {0, 1, 2}  # set from outside (the start of the steps): looked at again
    n = len(made)
    assert fu.present(10) == {0, 1, 2} and fu.present(10) is fu.up_robots
    assert fu.events[-1]["step"] == 7  # no change, no event
    fu.alive._box.put((keys.alive("s", "robot", 0, "a"), False))
    assert fu.present(11) == {1, 2}
    assert (fu.events[-1]["robot"], fu.events[-1]["event"], fu.events[-1]["step"]) == (
        0,
        "left",
        11,
    )
