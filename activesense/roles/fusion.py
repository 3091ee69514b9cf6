"""The fusion center's step (step 3 of a step k): joint propagation of the cross-covariances,
the CL update (Modified Householder QR), the target's Schmidt update with the fused robot
poses and its prediction to k+1, the ring's set-up.

The maths is the numerical packages': :func:`activesense.cl.propagate_joint`,
:func:`activesense.cl.cl_update`, :mod:`activesense.cl.observations` and
:mod:`activesense.estimation.consider`; this module sequences them.

References
----------
Dissertation (shared/seed/): Chapter 3 (Eq. 3.19, Eqs. 3.3-3.4), Chapter 5 (distributed
propagation, QR-compressed CL update).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from activesense.estimation import consider
from activesense.estimation.angles import wrap_angle
from activesense.roles import ring
from activesense.roles.params import FusionParams


class OwnBlock(Protocol):
    """A robot's propagated own block as :func:`step` reads it: an
    :class:`~activesense.roles.robot.OwnFilter`, or the wire's ``RobotReport`` as decoded (the
    fusion center passes it as it came: no copy into another object per robot and step)."""

    @property
    def pose(self) -> np.ndarray: ...
    @property
    def cov(self) -> np.ndarray: ...
    @property
    def phi(self) -> np.ndarray: ...


class RobotSensing(Protocol):
    """A robot's measurements as :func:`step` reads them: a :class:`~activesense.roles.sim.
    Sensing`, or the wire's ``RobotReport`` as decoded (the same object as its
    :class:`OwnBlock`)."""

    @property
    def rel(self) -> np.ndarray: ...
    @property
    def target(self) -> np.ndarray: ...
    @property
    def landmarks(self) -> np.ndarray: ...


@dataclass(frozen=True)
class FusionState:
    """The fusion center's belief: robots' joint posterior at k-1, target prior for k."""

    x: np.ndarray  # (N, 3)
    P: np.ndarray  # (3N, 3N); with a target (3N+4, 3N+4): [robots; target] jointly
    tx: np.ndarray  # (4,) target prior mean for k, or (0,)
    tP: np.ndarray  # (4, 4) or (0, 0)


@dataclass(frozen=True, slots=True)  # slots: half the cost of a frozen __init__, cold
class FusionOutput:
    """What the fusion center publishes at k."""

    x: np.ndarray  # (N, 3) robots' posterior
    P: np.ndarray  # (3N, 3N)
    accepted: int
    rejected: int
    x_post: np.ndarray  # target posterior at k
    P_post: np.ndarray
    x_pred: np.ndarray  # target prior for k+1
    P_pred: np.ndarray
    order: np.ndarray  # ring order (robot ids)
    cs: np.ndarray  # (m, 2) c_i = p_S_i(k) - p_T(k+1|k)
    objective0: float


def init(p: FusionParams) -> FusionState:
    """The fusion center's prior at k = 0.

    With a target, ``P`` is the joint covariance of [robot poses (3N); target (4)], the
    target's block equal to ``tP``: the target estimate is made from the robots' estimated
    positions, so its error is correlated with theirs, and :func:`step` carries that
    cross-covariance from step to step (independent at k = 0).
    """
    N = p.count
    x = p.spawn.copy()
    P = np.kron(np.eye(N), np.diag(np.square(p.pose_sigma0)))
    if p.target_enabled:
        tx = p.target_x0.copy()
        tP = p.target_P0.copy()
        C = np.zeros((3 * N, tx.size))  # P_RT, robots-target cross-covariance
        P = np.block([[P, C], [C.T, tP]])
    else:
        tx, tP = np.zeros(0), np.zeros((0, 0))
    return FusionState(x, P, tx, tP)


def step(
    p: FusionParams,
    fs: FusionState,
    states: Sequence[OwnBlock | None],
    measurements: Sequence[RobotSensing | None],
) -> tuple[FusionState, FusionOutput]:
    """Fuse step k: joint propagation, CL update, target update and prediction, ring set-up.

    ``states[i]`` is robot i's propagated own block (None: not heard from, kept as it was);
    ``measurements[i]`` its measurements (None: none).

    With a target, the robots-target cross-covariance P_RT (kept in ``fs.P``, see
    :func:`init`) is carried through every stage: the robots' propagation
    (:func:`~activesense.estimation.consider.propagate_cross`), the CL update (the target
    follows the robots through its correlation with them,
    :func:`~activesense.estimation.consider.correlated_update`), the target update
    (:func:`~activesense.estimation.consider.target_update`) and the target's prediction
    (:func:`~activesense.estimation.consider.predict`).
    """
    from activesense.cl import cl_update, propagate_joint
    from activesense.cl.observations import landmark_observations, relative_observations

    N = p.count
    n = 3 * N
    Phis = np.array([np.eye(3) if s is None else s.phi for s in states])
    covs = np.array(
        [
            fs.P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] if s is None else s.cov
            for i, s in enumerate(states)
        ]
    )
    x = np.array([fs.x[i] if s is None else s.pose for i, s in enumerate(states)])
    P = propagate_joint(fs.P[:n, :n], Phis, covs)
    tx, tP = fs.tx, fs.tP
    C = None  # P_RT, (3N, 4)
    if tx.size:
        C = consider.propagate_cross(fs.P[:n, n:], Phis)
    accepted = rejected = 0
    rel = lm = None
    if p.cl_enabled:
        rels = [np.zeros((0, 3)) if m is None else m.rel for m in measurements]
        rel, rejected = relative_observations(rels, p.sigma_range, p.sigma_bearing, x)
        if len(p.landmarks):
            lms = [np.zeros((0, 3)) if m is None else m.landmarks for m in measurements]
            lm = landmark_observations(lms, p.landmark_sigma_range, p.landmark_sigma_bearing)
    # rejected so far: left out by the short-range rule; then by the gate
    if rel is not None or lm is not None:
        res = cl_update(
            x.reshape(-1),
            P,
            rel,
            lm,
            p.landmarks if lm is not None else None,
            p.method,
            p.gate_prob,
        )
        x_new = np.asarray(res.x).reshape(N, 3).copy()  # headings wrapped by cl_update
        P_new = np.asarray(res.P)
        if C is not None:
            dx = x_new - x
            dx[:, 2] = wrap_angle(dx[:, 2])
            tx, tP, C = consider.correlated_update(tx, tP, C, P, P_new, dx.reshape(-1))
        x, P = x_new, P_new
        acc = np.asarray(res.accepted, dtype=bool)
        accepted = int(acc.sum())
        rejected += int((~acc).sum())
    order = np.array(p.ring.members, dtype=np.int64)
    cs = np.zeros((0, 2))
    obj0 = 0.0
    if tx.size:
        targets = [np.zeros(0) if m is None else m.target for m in measurements]
        tx, tP, C = consider.target_update(tx, tP, x, P, targets, p.sensors, C)
        if p.target is None:
            raise ValueError(f"a target prior {tx!r} with no target model (target is None)")
        x_pred, P_pred, C_pred = consider.predict(tx, tP, C, p.target.Phi, p.target.Q)
        P_joint = np.block([[P, C_pred], [C_pred.T, P_pred]])
        if order.size:
            cs = x[order, :2] - x_pred[:2]
            obj0 = ring.objective(p.ring, P_pred, cs)
    else:
        x_pred, P_pred = tx, tP
        P_joint = P
    out = FusionOutput(x, P, accepted, rejected, tx, tP, x_pred, P_pred, order, cs, obj0)
    return FusionState(x, P_joint, x_pred, P_pred), out
