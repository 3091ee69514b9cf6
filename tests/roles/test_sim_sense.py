"""The sim's sensing and move as arrays against the robot-by-robot, pair-by-pair and tick-by-tick
loops they replaced: the same random draws in the same order (the generator ends in the same
state), the same pairs, the same values to the last bit, for teams of 1-25 robots, with and
without a target, in and out of range."""

import dataclasses
import math

import numpy as np
import pytest

from activesense.estimation import measurement as meas
from activesense.estimation import planar
from activesense.estimation.angles import wrap_angle, wrap_scalar
from activesense.roles import sim
from activesense.roles.params import SimParams
from activesense.runtime import scenario as sc


def _sense_loop(p, world, rng):
    """The loop: for robot i, every robot j in range (range noise, then bearing noise), then
    its target measurement (:func:`meas.measure` plus sqrt(diag(R)) times the noise)."""
    out = []
    rows = world.poses.tolist()
    for i in range(p.count):
        rel = []
        if p.cl_enabled:
            for j in range(p.count):
                if j == i:
                    continue
                dist, brg0 = planar.range_bearing(rows[i], rows[j])
                if dist > p.cl_range or dist < 1e-9:
                    continue
                rng_m = dist + p.sigma_range * rng.standard_normal()
                brg = wrap_scalar(brg0 + p.sigma_bearing * rng.standard_normal())
                if rng_m > 0.0:
                    rel.append([j, rng_m, brg])
        z_t = np.zeros(0)
        if world.target.size:
            sensor = p.sensors[i]
            dist, _ = planar.range_bearing(rows[i], world.target[:2])
            if 1e-9 < dist <= p.target_range:
                z = meas.measure(world.target[:2], world.poses[i, :2], sensor)
                z = z + np.sqrt(np.diag(meas.noise_cov(sensor))) * rng.standard_normal(z.size)
                if sensor.kappa_theta:
                    z[-1] = wrap_angle(z[-1])
                z_t = z
        out.append((np.array(rel, dtype=float).reshape(-1, 3), z_t))
    return out


def _team(seed: int, most: int):
    """A random team size (1 to ``most``), its generator and the default scenario's sim."""
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, most + 1))
    return rng, N, SimParams.from_scenario(sc.load("default").with_overrides(robots_count=N))


@pytest.mark.parametrize("seed", range(16))
def test_the_array_sensing_draws_and_measures_as_the_loop(seed, sensor_kinds):
    rng, N, sp = _team(seed, 25)
    sp = dataclasses.replace(
        sp,
        cl_enabled=seed % 5 != 4,
        cl_range=float(rng.uniform(1.0, 12.0)),  # some robots out of each other's range
        sigma_range=float(rng.choice([0.05, 2.0])),  # 2 m: some ranges drawn negative
        sensors=tuple(sensor_kinds[int(k)] for k in rng.integers(0, 3, N)),
        target_range=float(rng.uniform(2.0, 15.0)),
    )
    poses = np.c_[rng.uniform(-6, 6, (N, 2)), rng.uniform(-3.1, 3.1, N)]
    if N > 2:
        poses[2, :2] = poses[1, :2]  # two robots on top of each other: no measurement
    target = np.array([0.5, -0.2, 0.1, 0.0]) if seed % 4 != 3 else np.zeros(0)
    e = np.zeros(3)
    world = sim.World(k=1, poses=poses, target=target, odometry=tuple((e, e, e) for _ in range(N)))
    rng_a, rng_b = np.random.default_rng(100 + seed), np.random.default_rng(100 + seed)
    got = sim.sense(sp, world, rng_a)
    want = _sense_loop(sp, world, rng_b)
    assert rng_a.bit_generator.state == rng_b.bit_generator.state  # the same draws
    assert len(got) == N
    for s, (rel, z_t) in zip(got, want, strict=True):
        assert s.rel.shape == rel.shape and s.target.shape == z_t.shape
        np.testing.assert_array_equal(s.rel, rel)
        np.testing.assert_array_equal(s.target, z_t)


def test_a_robot_on_the_target_or_beyond_its_range_measures_nothing(sensor_kinds):
    scn = sc.load("default").with_overrides(robots_count=3)
    sp = dataclasses.replace(
        SimParams.from_scenario(scn), target_range=5.0, sensors=(sensor_kinds[2],) * 3
    )
    poses = np.array([[0.0, 0.0, 0.0], [9.0, 0.0, 0.0], [3.0, 4.0, 1.0]])  # 0 m, 9 m, 5 m
    e = np.zeros(3)
    world = sim.World(1, poses, np.array([0.0, 0.0, 0.0, 0.0]), tuple((e, e, e) for _ in range(3)))
    got = sim.sense(sp, world, np.random.default_rng(0))
    assert [s.target.size for s in got] == [0, 0, 2]
    assert abs(got[2].target[0] - 5.0) < 1.0 and abs(got[2].target[1] - math.atan2(-4, -3)) < 0.2


def _apply_loop(p, world, commands, rng):
    """The sim's move robot by robot and tick by tick (:func:`planar.unicycle`), each noise
    drawn where it is used."""
    n, tick = p.ticks, p.dt / p.ticks
    poses, odo = [], []
    for i in range(p.count):
        pose = world.poses[i]
        goal = commands.get(i)
        v_c, w_c = planar.drive(pose, pose[:2] if goal is None else goal, p.v_max, p.dt, n)
        v_t = v_c + p.motion_noise * rng.standard_normal(n)
        w_t = w_c + p.motion_noise * rng.standard_normal(n)
        for j in range(n):
            pose = planar.unicycle(pose, v_t[j], w_t[j], tick)
        poses.append(pose)
        v_o = v_t + p.sigma_v * rng.standard_normal(n)
        odo.append((v_o, w_t + p.sigma_omega * rng.standard_normal(n), np.full(n, tick)))
    target = world.target
    if target.size and not p.target.static:
        target = p.target.Phi @ target + p.target.Lq @ rng.standard_normal(4)
    elif target.size:
        target = p.target.Phi @ target
    return np.array(poses), target, odo


@pytest.mark.parametrize("seed", range(8))
def test_the_move_draws_and_moves_as_the_tick_by_tick_loop_bit_for_bit(seed):
    rng, N, sp = _team(seed, 21)
    if seed % 2:
        sp = dataclasses.replace(sp, ticks=1)  # one tick: the arc
    poses = np.c_[rng.uniform(-6, 6, (N, 2)), rng.uniform(-3.1, 3.1, N)]
    target = np.array([0.5, -0.2, 0.1, 0.0])
    world = sim.World(k=3, poses=poses, target=target)
    # some robots commanded (some beyond the speed limit, one to where it is), some not
    commands = {i: poses[i, :2] + rng.normal(0, 0.3, 2) for i in range(N) if rng.random() < 0.8}
    if 0 in commands:
        commands[0] = poses[0, :2].copy()
    rng_a, rng_b = np.random.default_rng(7 + seed), np.random.default_rng(7 + seed)
    got = sim.apply(sp, world, commands, rng_a)
    want_poses, want_target, want_odo = _apply_loop(sp, world, commands, rng_b)
    assert rng_a.bit_generator.state == rng_b.bit_generator.state
    np.testing.assert_array_equal(got.poses, want_poses)
    np.testing.assert_array_equal(got.target, want_target)
    assert got.k == 4
    for g, w in zip(got.odometry, want_odo, strict=True):
        for a, b in zip(g, w, strict=True):
            np.testing.assert_array_equal(a, b)


def test_ticks_of_the_unicycle_are_the_unicycle_tick_by_tick():
    rng = np.random.default_rng(5)
    for _ in range(200):
        pose = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-3.2, 3.2)])
        v = rng.uniform(-1, 1, 4).tolist()
        w = [0.0, 1e-13, *rng.uniform(-3, 3, 2).tolist()]  # straight, all but straight, arcs
        want = pose
        for vj, wj in zip(v, w, strict=True):
            want = planar.unicycle(want, vj, wj, 0.05)
        np.testing.assert_array_equal(planar.unicycle_ticks(pose, v, w, 0.05), want)
