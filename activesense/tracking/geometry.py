"""Feasible sets of Section 3.3.4 and the curve Theta of Lemma 13 / Figure 3.6."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from activesense.tracking.single import case_of

#: An arc (cx, cy, R, start, sweep) of Theta: center, radius, start angle and signed sweep.
_Arc = tuple[float, float, float, float, float]


def theta_arcs(c: Sequence[float] | npt.NDArray[np.float64], r: float, rho: float) -> list[_Arc]:
    """The curve Theta of Figure 3.6 as circular arcs (the boundary part facing the target).

    Parameters
    ----------
    c : (2,) array_like
        Disk center relative to the predicted target [m].
    r : float
        Reach, clipped to ||c|| (Eq. (3.27)).
    rho : float
        Minimum distance [m].

    Returns
    -------
    list of (cx, cy, R, start, sweep)
        Arcs in order along Theta (ADB in Case I, EGF in Case II, AEGFB in Case III); a
        point (R = 0) for r = 0 and for Case IV (D').

    References
    ----------
    Chapter 3, Lemma 13, Remark 14, Figure 3.6.
    """
    c1, c2 = float(c[0]), float(c[1])
    cn = math.hypot(c1, c2)
    r = min(float(r), cn)
    case = case_of(cn, r, rho)
    if case == "r=0":
        return [(c1, c2, 0.0, 0.0, 0.0)]
    th = math.atan2(c2, c1)
    if case == "IV":
        k = (cn + r) / cn
        return [(c1 * k, c2 * k, 0.0, 0.0, 0.0)]
    beta = math.acos(min(1.0, r / cn))
    if case == "I":
        return [(c1, c2, r, th + math.pi - beta, 2.0 * beta)]
    varpi = math.acos(max(-1.0, min(1.0, (rho * rho + cn * cn - r * r) / (2.0 * rho * cn))))
    if case == "II":
        return [(0.0, 0.0, rho, th + varpi, -2.0 * varpi)]
    gamma = math.acos(max(-1.0, min(1.0, (r * r + cn * cn - rho * rho) / (2.0 * r * cn))))
    return [
        (c1, c2, r, th + math.pi - beta, beta - gamma),
        (0.0, 0.0, rho, th + varpi, -2.0 * varpi),
        (c1, c2, r, th + math.pi + gamma, beta - gamma),
    ]


def _arc_points(arcs: Sequence[_Arc], u: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Points at arc-length fractions u in [0, 1] along the arcs."""
    lengths = np.array([R * abs(sw) for (_, _, R, _, sw) in arcs])
    total = lengths.sum()
    if total == 0.0:
        cx, cy = arcs[0][0], arcs[0][1]
        return np.tile([cx, cy], (np.size(u), 1))
    s = np.asarray(u) * total
    edges = np.concatenate([[0.0], np.cumsum(lengths)])
    idx = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(arcs) - 1)
    out = np.empty((np.size(u), 2))
    for j, (cx, cy, R, st, sw) in enumerate(arcs):
        sel = idx == j
        if not np.any(sel):
            continue
        frac = (s[sel] - edges[j]) / lengths[j] if lengths[j] > 0 else np.zeros(sel.sum())
        ang = st + sw * np.clip(frac, 0.0, 1.0)
        out[sel, 0] = cx + R * np.cos(ang)
        out[sel, 1] = cy + R * np.sin(ang)
    return out


def theta_grid(
    c: Sequence[float] | npt.NDArray[np.float64], r: float, rho: float, cells: int
) -> npt.NDArray[np.float64]:
    """Theta cut into ``cells`` arcs of equal length: the cells + 1 cell ends (GBES grid).

    Returns
    -------
    (cells + 1, 2) ndarray, or (1, 2) when Theta is a point.

    References
    ----------
    Chapter 3, Section 3.7 (GBES, 24 cells).
    """
    arcs = theta_arcs(c, r, rho)
    if all(a[2] == 0.0 for a in arcs):
        return np.array([[arcs[0][0], arcs[0][1]]])
    return _arc_points(arcs, np.linspace(0.0, 1.0, int(cells) + 1))


def theta_random(
    c: Sequence[float] | npt.NDArray[np.float64], r: float, rho: float, rng: np.random.Generator
) -> npt.NDArray[np.float64]:
    """A point drawn uniformly (by arc length) on Theta (the RM baseline of Section 3.7)."""
    arcs = theta_arcs(c, r, rho)
    s = rng.uniform() * sum(R * abs(sw) for (_, _, R, _, sw) in arcs)
    for j, (cx, cy, R, st, sw) in enumerate(arcs):
        length = R * abs(sw)
        if s <= length or j == len(arcs) - 1:
            frac = min(s / length, 1.0) if length > 0 else 0.0
            ang = st + sw * frac
            return np.array([cx + R * math.cos(ang), cy + R * math.sin(ang)])
        s -= length
    # not reached (theta_arcs returns at least one arc, and the last one returns): for mypy
    raise AssertionError(f"theta_arcs({c!r}, {r!r}, {rho!r}) returned no arc")


def project_feasible(
    ps: npt.NDArray[np.float64],
    cs: npt.NDArray[np.float64],
    rs: npt.NDArray[np.float64],
    rhos: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Euclidean projection of each p_i onto {||p - c_i|| <= r_i, ||p|| >= rho_i}.

    Parameters
    ----------
    ps, cs : (M, 2) ndarray
    rs, rhos : (M,) ndarray
        (rs already clipped to ||c_i||.)

    Returns
    -------
    (M, 2) ndarray
        The nearest feasible point (one of: p itself, its radial projection onto the disk, its
        radial push out of the collision disk, or an intersection E/F); D' when the set is
        empty (Case IV).

    References
    ----------
    Chapter 3, Section 3.7 (GDC projects each iterate back into the feasible region).
    """
    tol = 1e-12
    d = ps - cs
    dn = np.hypot(d[:, 0], d[:, 1])
    pn = np.hypot(ps[:, 0], ps[:, 1])
    cn = np.hypot(cs[:, 0], cs[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        # candidate 1: onto the disk
        k1 = np.where(dn > rs, rs / dn, 1.0)
        q1 = cs + d * k1[:, None]
        # candidate 2: out of the collision disk (from p, then from q1)
        k2 = np.where(pn < rhos, rhos / pn, 1.0)
        q2 = ps * k2[:, None]
        # candidates 3, 4: E and F
        phic = np.arctan2(cs[:, 1], cs[:, 0])
        cw = (rhos**2 + cn**2 - rs**2) / (2.0 * rhos * cn)
        w = np.arccos(np.clip(cw, -1.0, 1.0))
        e = np.stack([rhos * np.cos(phic - w), rhos * np.sin(phic - w)], axis=1)
        f = np.stack([rhos * np.cos(phic + w), rhos * np.sin(phic + w)], axis=1)
    cands = np.stack([ps, q1, q2, e, f], axis=1)  # (M, 5, 2)
    dc = np.hypot(cands[..., 0] - cs[:, None, 0], cands[..., 1] - cs[:, None, 1])
    nc = np.hypot(cands[..., 0], cands[..., 1])
    slack = tol * (1.0 + cn + rs + rhos)[:, None]
    ok = (dc <= rs[:, None] + slack) & (nc >= rhos[:, None] - slack) & np.isfinite(dc)
    dist = np.hypot(cands[..., 0] - ps[:, None, 0], cands[..., 1] - ps[:, None, 1])
    dist = np.where(ok, dist, np.inf)
    j = np.argmin(dist, axis=1)
    out = cands[np.arange(ps.shape[0]), j]
    empty = ~np.isfinite(dist[np.arange(ps.shape[0]), j])
    if np.any(empty):
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(cn > 0, (cn + rs) / cn, 1.0)
        out[empty] = cs[empty] * k[empty, None]
    return out
