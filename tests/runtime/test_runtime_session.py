"""The session library's ring is Algorithm 2 as the tracking library implements it, and the
in-process run is deterministic."""

import numpy as np
import pytest

from activesense.runtime import inprocess
from activesense.runtime import scenario as sc
from activesense.runtime import session as ss
from activesense.tracking import gsr


def _fusion_output(scn, seed):
    rng = np.random.default_rng(seed)
    world = ss.sim_init(scn, rng)
    sensing = ss.sim_sense(scn, world, rng)
    filters = [
        ss.robot_propagate(scn, ss.robot_init(scn, i), s.v, s.omega, s.dt)
        for i, s in zip(scn.robot_ids, sensing, strict=True)
    ]
    return ss.fusion_step(scn, ss.fusion_init(scn), filters, sensing)[1]


@pytest.mark.parametrize("robots", [1, 3, 6])
@pytest.mark.parametrize("seed", [0, 1])
def test_turn_by_turn_ring_equals_the_library_gsr(robots, seed):
    scn = sc.load("default").with_overrides(robots_count=robots)
    out = _fusion_output(scn, seed)
    turns = ss.ring_run(scn, out)
    sensors = ss.ring_sensors(scn, out.order)
    ps, info = gsr(
        out.P_pred[:2, :2],
        out.cs,
        scn.robots.v_max * scn.dt,
        scn.robots.rho,
        sensors,
        max_sweeps=scn.ring.max_sweeps,
        rtol=scn.ring.rtol,
        return_info=True,
    )
    assert turns[-1].done and turns[-1].sweep + 1 == info["sweeps"]
    assert len(turns) == info["sweeps"] * robots
    np.testing.assert_allclose(turns[-1].ss, ps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(turns[-1].objective, info["objectives"][-1], rtol=1e-9)


def test_inprocess_is_deterministic():
    scn = sc.load("default").with_overrides(steps=3)
    a, b = inprocess.run(scn), inprocess.run(scn)
    assert a["sweeps"] == b["sweeps"] and len(a["latency_ns"]) == 3
