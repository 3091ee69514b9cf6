"""Each role's library calls run once on throwaway data before a session's clock starts."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from activesense.roles import fusion, ring, robot, sim
from activesense.roles.params import FusionParams, RobotParams, SimParams
from activesense.roles.strategies import Belief, strategy_for

if TYPE_CHECKING:
    from activesense.runtime.scenario import Scenario


def warm_up(scn: Scenario, role: str) -> None:
    """Run each library call of the process ``role`` ("sim", "fusion", "robot") once.

    First calls import lazily (scipy.sparse, scipy.stats) and fill caches: about a second of
    CPU per process that would otherwise land in step 0 of a session. Results are discarded;
    nothing of the session's state or randomness is touched.
    """
    rng = np.random.default_rng(12345)
    sp, rp, fp = SimParams.from_scenario(scn), RobotParams.from_scenario(scn), None
    world = sim.init(sp, rng)
    sensing = sim.sense(sp, world, rng)
    if role == "sim":
        sim.apply(sp, world, {}, rng)
        return
    fp = FusionParams.from_scenario(scn)
    filters = [robot.init(rp, i) for i in scn.robot_ids]
    one = (np.array([0.1]), np.array([0.01]), np.array([scn.dt / scn.odometry_rate]))
    filters = [robot.propagate(rp, f, *one) for f in filters]
    _, out = fusion.step(fp, fusion.init(fp), filters, sensing)
    if role == "fusion":
        return
    if out.order.size:
        ring.step(fp.ring, out, None)
    strategy = strategy_for(scn)
    i = scn.robots.count - 1  # a follower, in a formation of more than one
    local = strategy.step_local(strategy.init_local(i), *one, sensing[i].rel)
    strategy.warm_up(Belief(i, 0, filters[i].pose, out, None, local))
