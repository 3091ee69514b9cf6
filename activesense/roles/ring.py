"""The Gauss-Seidel ring of one step (step 4 of a step k): one robot's turn (Algorithm 2,
Eqs. 3.81-3.82), the stop rule, and a whole ring played in one process.

The turn's maths is :mod:`activesense.tracking.conditional` (its fast path) or the validated
library calls :func:`activesense.tracking.conditional_prior` / :func:`~activesense.tracking.
optimal_single` off that path; this module only sequences the turns.

References
----------
Dissertation (shared/seed/), Chapter 3 (Algorithm 2, Eqs. 3.26, 3.81-3.82).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from activesense.roles.params import RingParams
from activesense.tracking import conditional as cond
from activesense.tracking import gsr_converged
from activesense.tracking.single import _kernel_module

if TYPE_CHECKING:  # roles.fusion imports this module
    from activesense.roles.fusion import FusionOutput


@dataclass(frozen=True, slots=True)  # slots: half the cost of a frozen __init__, cold
class Turn:
    """One ring turn as the wire carries it (a :class:`~activesense.runtime.messages.Proposal`)."""

    robot: int
    sweep: int
    turn: int
    s: np.ndarray
    ss: np.ndarray
    objective: float
    prev_objective: float
    done: bool


class LastTurn(Protocol):
    """The turn :func:`step` follows, as it reads it: a :class:`Turn`, or the wire's
    ``Proposal`` as decoded (a robot passes its predecessor's as it came)."""

    @property
    def sweep(self) -> int: ...
    @property
    def turn(self) -> int: ...
    @property
    def ss(self) -> np.ndarray: ...
    @property
    def objective(self) -> float: ...
    @property
    def prev_objective(self) -> float: ...


def _ids(p: RingParams, order: Iterable[int] | None) -> list[int]:
    """The ring's robots ``order`` as a list of ints (None: every member); an array by one
    ``tolist`` (iterating it would make a numpy scalar of each id)."""
    if order is None:
        return list(p.members)
    if type(order) is np.ndarray and order.dtype.kind == "i":
        return order.tolist()
    return [int(j) for j in order]


def _weights(p: RingParams, order: Sequence[int]) -> tuple[list[float], list[float]] | None:
    """(a, b) of the robots ``order`` (None: an id outside the ring's robots)."""
    a_id, b_id = p.info_d, p.info_theta
    if order and not (min(order) >= 0 and max(order) < len(a_id)):
        return None
    return [a_id[j] for j in order], [b_id[j] for j in order]


def objective(
    p: RingParams, P_pred: np.ndarray, ss: np.ndarray, order: Iterable[int] | None = None
) -> float:
    """Trace of the posterior position covariance with relative positions ``ss`` of the ring's
    robots ``order`` (robot ids; default every member), Eq. (3.26)."""
    order = _ids(p, order)
    w = _weights(p, order)
    fast = None if w is None else cond.objective_scalar(P_pred, ss, *w)
    if fast is not None:
        return fast
    from activesense.tracking import objective as trace_objective

    return float(trace_objective(P_pred[:2, :2], ss, p.sensors_in(order)))


def turn(
    p: RingParams,
    P_pred: np.ndarray,
    cs: np.ndarray,
    ss: np.ndarray,
    t: int,
    evaluate: bool = True,
    order: Iterable[int] | None = None,
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """Turn t of the ring: robot order[t] solves Eq. (3.81) on P_i of Eq. (3.82).

    Parameters
    ----------
    P_pred : (4, 4) ndarray
        Target prior covariance for k+1.
    cs : (m, 2) ndarray
        c_j = p_S_j(k) - p_T(k+1|k) of every ring robot (ring order).
    ss : (m, 2) ndarray
        Every ring robot's latest proposal (ring order; s^(0) = c).
    t : int
        Whose turn.
    evaluate : bool
        Evaluate the objective (only the stop rule needs it, at a sweep's last turn).
    order : sequence of int, optional
        The ring's robots (ids, ring order); default every member.

    Returns
    -------
    s : (2,) ndarray
        The new proposal s_t.
    ss : (m, 2) ndarray
        The proposals with s_t replaced.
    obj : float or None
        The objective with the new proposals (None unless ``evaluate``).
    """
    order = _ids(p, order)
    fast = _turn_compiled(p, P_pred, cs, ss, t, evaluate, order)
    if fast is not None:
        return fast
    return _turn_scalar(p, P_pred, cs, ss, t, evaluate, order)


def _turn_scalar(
    p: RingParams,
    P_pred: np.ndarray,
    cs: np.ndarray,
    ss: np.ndarray,
    t: int,
    evaluate: bool,
    order: list[int],
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """:func:`turn` by the scalar path of :mod:`activesense.tracking.conditional`, or by the
    validated library calls off it (which raise on bad input)."""
    w = _weights(p, order)
    ok_c = cs.ndim == 2 and cs.shape[1] == 2 and 0 <= t < len(cs)
    s = None
    if w is not None and ok_c:
        s = cond.best_response_scalar(P_pred, ss, cs[t], t, p.r, p.rho, *w)
    if s is None:  # off the fast path: the library's validated calls (they raise on bad input)
        from activesense.tracking import conditional_prior, optimal_single

        sensors = p.sensors_in(order)
        others = [j for j in range(len(order)) if j != t]
        P_i = conditional_prior(
            P_pred[:2, :2], ss[others].reshape(-1, 2), [sensors[j] for j in others]
        )
        s = np.asarray(optimal_single(P_i, cs[t], p.r, p.rho, sensors[t]), dtype=float)
    ss = ss.copy()
    ss[t] = s
    return s, ss, (objective(p, P_pred, ss, order) if evaluate else None)


def _turn_compiled(
    p: RingParams,
    P_pred: np.ndarray,
    cs: np.ndarray,
    ss: np.ndarray,
    t: int,
    evaluate: bool,
    order: list[int],
) -> tuple[np.ndarray, np.ndarray, float | None] | None:
    """:func:`turn` in one compiled call (:func:`activesense.tracking._kernel.ring_turn`) on
    arrays as the wire and the fusion step give them: 2-D float64, C-contiguous, writeable.
    None for anything else, or off the kernel's domain: the scalar and library path of
    :func:`turn` then decides (and raises on bad input). The same numbers as that scalar path
    (tests/roles/test_roles.py); a turn's Python is a few calls instead of a
    few dozen, which a session's robots pay cold at every turn (docs/cpu.md)."""
    w = _weight_arrays(p, order)
    if w is None or not _step_ready(P_pred, cs):
        return None
    return _kernel_turn(p, P_pred, cs, ss, t, evaluate, order, w, _kernel_module())


def _step_ready(P_pred: np.ndarray, cs: np.ndarray) -> bool:
    """Are the fusion output's prior and c_j what the compiled turn takes (the checks of
    :func:`_turn_compiled` that hold for every turn of a step)?"""
    return (
        _ready(P_pred)
        and P_pred.shape[0] >= 2
        and P_pred.shape[1] >= 2
        and type(cs) is np.ndarray
        and cs.ndim == 2
        and cs.shape[1] == 2
    )


def _kernel_turn(
    p: RingParams,
    P_pred: np.ndarray,
    cs: np.ndarray,
    ss: np.ndarray,
    t: int,
    evaluate: bool,
    order: list[int],
    w: tuple[np.ndarray, np.ndarray],
    k: Any,
) -> tuple[np.ndarray, np.ndarray, float | None] | None:
    """:func:`_turn_compiled` once its weights ``w`` and :func:`_step_ready` are settled: the
    checks of this turn (t, the proposals ``ss``) and the call of the kernel module ``k``."""
    m = len(order)
    if not (0 <= t < m and t < len(cs) and _ready(ss) and ss.shape[0] == m and ss.shape[1] == 2):
        return None
    c1, c2 = cs[t].tolist()
    ss = ss.copy()
    x, y, obj, status = k.ring_turn(
        P_pred, ss, c1, c2, math.hypot(c1, c2), t, p.r, p.rho, w[0], w[1], evaluate
    )
    if status == k.TURN_OFF_PRIOR:
        return None
    s = ss[t]  # the kernel wrote s_t = (x, y) there: a view, no array made from a list
    if not evaluate:
        return s, ss, None
    if status == k.TURN_OFF_OBJECTIVE:  # the validated library call decides (or raises)
        obj = objective(p, P_pred, ss, order)
    return s, ss, obj


def _ready(a: object) -> bool:
    """Is ``a`` a 2-D C-contiguous writeable float64 array (the one signature the compiled
    turn is compiled for: another would compile another, in the middle of a session)?"""
    return (
        type(a) is np.ndarray
        and a.dtype == _F64
        and a.ndim == 2
        and a.flags.c_contiguous
        and a.flags.writeable
    )


_F64 = np.dtype(np.float64)

#: (id of the RingParams, order) -> (those params, a_j, b_j as float64 arrays)
_WEIGHTS: dict[tuple[int, tuple[int, ...]], tuple[RingParams, np.ndarray, np.ndarray]] = {}


def _weight_arrays(p: RingParams, order: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`_weights` as float64 arrays, kept by order (the order is mostly the same step
    after step); None for an id outside the ring's robots."""
    key = (id(p), tuple(order))
    hit = _WEIGHTS.get(key)
    if hit is not None and hit[0] is p:
        return hit[1], hit[2]
    w = _weights(p, order)
    if w is None:
        return None
    if len(_WEIGHTS) >= 64:
        _WEIGHTS.clear()
    a, b = np.array(w[0], dtype=np.float64), np.array(w[1], dtype=np.float64)
    _WEIGHTS[key] = (p, a, b)
    return a, b


def done(p: RingParams, sweep: int, t: int, m: int, prev_obj: float, obj: float) -> bool:
    """Does the ring stop after turn t of ``sweep``? Only at a sweep's end: max sweeps or a
    relative change under rtol (the library's own stop rule, shared with ``tracking.gsr``)."""
    if t != m - 1:
        return False
    if sweep + 1 >= p.max_sweeps:
        return True
    return bool(gsr_converged(prev_obj, obj, p.rtol))


def setup(p: RingParams, out: FusionOutput, present: Iterable[int]) -> FusionOutput:
    """``out`` (a :class:`~activesense.roles.fusion.FusionOutput`) with the ring restricted
    to the robots ``present`` (ids; those the fusion center heard from and sees alive), in
    ring order: order, c_i and the initial objective."""
    order = _ids(p, out.order)
    here = {int(q) for q in present}
    keep = [t for t, j in enumerate(order) if j in here]
    if len(keep) == len(order):
        return out
    new_order = np.array([order[t] for t in keep], dtype=np.int64)
    cs = out.cs[keep] if len(out.cs) == len(order) else np.zeros((0, 2))
    obj0 = objective(p, out.P_pred, cs, new_order) if len(keep) else 0.0
    return dataclasses.replace(out, order=new_order, cs=cs, objective0=obj0)


class Ring:
    """The ring of one step on the fusion output ``out``, as its turns read it: the order, the
    robots' weights, the kernel and the checks of ``out``'s arrays are settled once (a robot
    plays one turn or more of the step; at each they were a few Python calls more, paid cold:
    docs/cpu.md). :meth:`step` is :func:`step`."""

    __slots__ = ("p", "out", "order", "m", "w", "k")

    def __init__(self, p: RingParams, out: FusionOutput):
        self.p, self.out = p, out
        self.order = _ids(p, out.order)
        self.m = len(self.order)
        w = _weight_arrays(p, self.order)
        ok = w is not None and _step_ready(out.P_pred, out.cs)
        self.w = w if ok else None  # None: every turn goes the scalar and library path
        self.k = _kernel_module() if ok else None

    def step(self, last: LastTurn | None) -> Turn:
        """The turn that follows ``last`` (None: the first turn of the step)."""
        p, out, order, m = self.p, self.out, self.order, self.m
        if last is None:
            sweep, t, ss, prev = 0, 0, out.cs, out.objective0
        elif last.turn == m - 1:
            sweep, t, ss, prev = last.sweep + 1, 0, last.ss, last.objective
        else:
            sweep, t, ss, prev = last.sweep, last.turn + 1, last.ss, last.prev_objective
        last_turn = t == m - 1
        fast = None
        if self.w is not None:
            fast = _kernel_turn(p, out.P_pred, out.cs, ss, t, last_turn, order, self.w, self.k)
        if fast is None:
            fast = _turn_scalar(p, out.P_pred, out.cs, ss, t, last_turn, order)
        s, ss, evaluated = fast
        # evaluated once per sweep, at its end (all the stop rule needs): None on the other
        # turns (the test on None, not on last_turn, is the same one and tells mypy obj is a
        # float); the stop rule looks only at a sweep's end
        obj = prev if evaluated is None else evaluated
        stop = last_turn and done(p, sweep, t, m, prev, obj)
        return Turn(order[t], sweep, t, s, ss, obj, prev, stop)


def step(p: RingParams, out: FusionOutput, last: LastTurn | None) -> Turn:
    """The turn that follows ``last`` (None: the first turn of the step) on the fusion
    output ``out`` (:meth:`Ring.step`; a robot that plays more turns of a step keeps its
    :class:`Ring`)."""
    return Ring(p, out).step(last)


def run(p: RingParams, out: FusionOutput) -> list[Turn]:
    """The whole ring of one step, in one process (the in-process reference)."""
    turns: list[Turn] = []
    if len(out.order) == 0:
        return turns
    last = None
    rg = Ring(p, out)
    while True:
        last = rg.step(last)
        turns.append(last)
        if last.done:
            return turns


def final_proposal(turns: list[Turn], order: Iterable[int], i: int) -> np.ndarray | None:
    """Robot i's final proposal s_i of a played ring (None: not in it, or no ring)."""
    order = [int(j) for j in order]
    if not turns or i not in order:
        return None
    return turns[-1].ss[order.index(i)]
