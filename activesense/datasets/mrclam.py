"""UTIAS MR.CLAM reader: barcodes to subjects, time alignment to a fixed step, odometry segments.

A folder of the dataset (``Barcodes.dat``, ``Landmark_Groundtruth.dat``, ``RobotN_Odometry.dat``,
``RobotN_Measurement.dat``, ``RobotN_Groundtruth.dat``; 4 comment lines each, whitespace
columns) is read by :func:`load_mrclam`; :func:`align` puts it on a fixed time grid:

* measurement barcodes become subjects through ``Barcodes.dat``; barcodes not in the table
  (34, 43, 50, 52 in Dataset 6) are dropped; subjects 1..N are robots, the others landmarks;
* a measurement stamped in ``(t_{k-1}, t_k]`` is processed at step ``k``;
* odometry (commanded ``v, omega``, piecewise constant between stamps; zero before a robot's
  first stamp) becomes, per step and robot, the list of constant-velocity segments that cover
  ``[t_{k-1}, t_k]``, so the filter integrates it exactly tick by tick;
* ground truth is interpolated at the grid times (heading through its unwrapped form) and is
  NaN outside each robot's ground-truth span, so evaluation stays inside it.

Reference: K. Leung, Y. Halpern, T. Barfoot, H. Liu, "The UTIAS Multi-Robot Cooperative
Localization and Mapping Dataset", IJRR 30(8), 2011.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from activesense.estimation.angles import wrap_angle


class MrclamFileError(ValueError):
    """A line of an MR.CLAM file that is not what it should be.

    Parameters
    ----------
    path : Path
        The file.
    line : int or None
        Its line number (1-based, comment lines counted), None for the file as a whole.
    problem : str
        What is wrong, with the offending text.
    """

    def __init__(self, path: Path, line: int | None, problem: str):
        self.path, self.line, self.problem = Path(path), line, problem
        where = f"{path}, line {line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {problem}")


def _bad_line(path: Path, ncols: int) -> MrclamFileError | None:
    """The first data line of ``path`` that is not ``ncols`` finite numbers, as an error."""
    with open(path, errors="replace") as f:
        for n, raw in enumerate(f, start=1):
            text = raw.split("#", 1)[0].strip()
            if not text:
                continue
            cols = text.split()
            cut = "" if raw.endswith("\n") else " (the file ends in this line: cut short?)"
            if len(cols) != ncols:
                return MrclamFileError(
                    path, n, f"expected {ncols} numbers, got {len(cols)}: {text[:60]!r}{cut}"
                )
            try:
                vals = [float(c) for c in cols]
            except ValueError:
                return MrclamFileError(path, n, f"not {ncols} numbers: {text[:60]!r}{cut}")
            if not all(np.isfinite(vals)):
                return MrclamFileError(path, n, f"a value is not finite: {text[:60]!r}")
    return None


def _ends_in_newline(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() == 0:
            return True
        f.seek(-1, 2)
        return f.read(1) == b"\n"


def _read(path: Path, ncols: int) -> np.ndarray:
    """The data rows of an MR.CLAM file, ``(rows, ncols)``.

    Raises FileNotFoundError for a missing file and :class:`MrclamFileError` (a ValueError
    naming the file and its line) for a line that is not ``ncols`` finite numbers and for a
    file without data rows (only its header). A last line without its newline (a file cut
    short) that still reads as ``ncols`` numbers is taken, with a warning naming the file.
    """
    if not path.is_file():
        raise FileNotFoundError(f"MR.CLAM file missing: {path}")
    try:
        with warnings.catch_warnings():  # an empty file: said below, with its name
            warnings.simplefilter("ignore", UserWarning)
            a = np.loadtxt(path, comments="#", ndmin=2)  # the fast path; the slow one says where
    except ValueError:
        a = None
    if a is None or (a.size and a.shape[1] != ncols) or not np.all(np.isfinite(a)):
        err = _bad_line(path, ncols)
        if err is not None:
            raise err
        raise MrclamFileError(path, None, f"does not read as {ncols} columns of numbers")
    if a.size == 0:
        raise MrclamFileError(path, None, "no data rows (only its header): a file cut short?")
    if not _ends_in_newline(path):
        with open(path, "rb") as f:
            lines = sum(1 for _ in f)
        warnings.warn(
            f"{path}, line {lines}: the file ends without a newline (cut short?); "
            "its last line read as a row",
            stacklevel=3,
        )
    return a


@dataclass(frozen=True)
class MrclamData:
    """One MR.CLAM dataset as read from its folder.

    Attributes
    ----------
    n_robots : int
        Number of robots (subjects 1..n_robots).
    landmark_ids : (L,) ndarray of int
        Subject number of each landmark.
    landmarks : (L, 2) ndarray
        Landmark positions (m).
    odometry : list of (K_i, 3) ndarray
        Per robot ``[time, v, omega]`` sorted by time.
    measurements : list of (M_i, 4) ndarray
        Per robot ``[time, subject, range, bearing]``; unknown barcodes dropped.
    groundtruth : list of (G_i, 4) ndarray
        Per robot ``[time, x, y, theta]``.
    dropped : int
        Number of measurements whose barcode is not in ``Barcodes.dat``.
    """

    n_robots: int
    landmark_ids: np.ndarray
    landmarks: np.ndarray
    odometry: list[np.ndarray] = field(repr=False)
    measurements: list[np.ndarray] = field(repr=False)
    groundtruth: list[np.ndarray] = field(repr=False)
    dropped: int = 0


def load_mrclam(folder: str | Path, n_robots: int = 5) -> MrclamData:
    """Read an MR.CLAM dataset folder.

    Parameters
    ----------
    folder : str or Path
        The dataset folder (e.g. ``.../mrclam/Dataset6``).
    n_robots : int
        Robots are subjects 1..n_robots (5 in every MR.CLAM dataset).

    Returns
    -------
    MrclamData
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"MR.CLAM folder not found: {folder}")
    codes = _read(folder / "Barcodes.dat", 2).astype(int)
    code_to_subject = {int(b): int(s) for s, b in codes}
    lmk = _read(folder / "Landmark_Groundtruth.dat", 5)
    odometry, measurements, groundtruth = [], [], []
    dropped = 0
    for i in range(1, n_robots + 1):
        odo = _read(folder / f"Robot{i}_Odometry.dat", 3)
        odo = odo[np.argsort(odo[:, 0], kind="stable")]
        meas = _read(folder / f"Robot{i}_Measurement.dat", 4)
        subj = np.array([code_to_subject.get(int(b), -1) for b in meas[:, 1]], dtype=float)
        known = subj > 0
        dropped += int(np.count_nonzero(~known))
        meas = np.c_[meas[known, 0], subj[known], meas[known, 2], meas[known, 3]]
        gt = _read(folder / f"Robot{i}_Groundtruth.dat", 4)
        gt = gt[np.argsort(gt[:, 0], kind="stable")]
        odometry.append(odo)
        measurements.append(meas[np.argsort(meas[:, 0], kind="stable")])
        groundtruth.append(gt)
    return MrclamData(
        n_robots=n_robots,
        landmark_ids=lmk[:, 0].astype(int),
        landmarks=lmk[:, 1:3].copy(),
        odometry=odometry,
        measurements=measurements,
        groundtruth=groundtruth,
        dropped=dropped,
    )


@dataclass(frozen=True)
class AlignedRun:
    """A dataset on a fixed time grid.

    Attributes
    ----------
    times : (T,) ndarray
        Grid times ``t_0 + k dt`` (s, dataset clock).
    truth : (T, N, 3) ndarray
        Interpolated ground-truth poses, NaN outside each robot's ground-truth span.
    segments : list of list of (S, 3) ndarray
        ``segments[k][i]``: robot i's ``[v, omega, duration]`` pieces covering
        ``[t_{k-1}, t_k]`` (empty for k = 0).
    rel : list of (m_k, 4) ndarray
        Robot-to-robot measurements processed at step k: ``[observer, observed, range,
        bearing]`` (0-based robot indices).
    lm : list of (l_k, 4) ndarray
        Landmark measurements at step k: ``[observer, landmark index, range, bearing]``.
    landmarks : (L, 2) ndarray
        Landmark positions, indexed by the landmark column of ``lm``.
    """

    times: np.ndarray
    truth: np.ndarray
    segments: list[list[np.ndarray]] = field(repr=False)
    rel: list[np.ndarray] = field(repr=False)
    lm: list[np.ndarray] = field(repr=False)
    landmarks: np.ndarray = field(repr=False)


def _interp_truth(gt: np.ndarray, times: np.ndarray) -> np.ndarray:
    out = np.full((len(times), 3), np.nan)
    if len(gt) < 2:
        return out
    inside = (times >= gt[0, 0]) & (times <= gt[-1, 0])
    t = times[inside]
    out[inside, 0] = np.interp(t, gt[:, 0], gt[:, 1])
    out[inside, 1] = np.interp(t, gt[:, 0], gt[:, 2])
    out[inside, 2] = wrap_angle(np.interp(t, gt[:, 0], np.unwrap(gt[:, 3])))
    return out


def _segments(odo: np.ndarray, t_lo: float, t_hi: float) -> np.ndarray:
    """Constant-velocity pieces of one robot's odometry over [t_lo, t_hi]."""
    # Velocity in force at t: the last stamp <= t (zero before the first stamp).
    stamps = odo[:, 0]
    i0 = np.searchsorted(stamps, t_lo, side="right")
    i1 = np.searchsorted(stamps, t_hi, side="left")
    bounds = np.r_[t_lo, stamps[i0:i1], t_hi]
    idx = np.arange(i0 - 1, i1)  # velocity index in force on each piece
    dur = np.diff(bounds)
    vel = np.zeros((len(idx), 2))
    ok = idx >= 0
    vel[ok] = odo[idx[ok], 1:3]
    keep = dur > 0
    seg = np.c_[vel[keep], dur[keep]]
    if len(seg) > 1:  # merge consecutive equal commands (commanded velocities repeat)
        change = np.r_[True, np.any(seg[1:, :2] != seg[:-1, :2], axis=1)]
        groups = np.cumsum(change) - 1
        merged = np.zeros((groups[-1] + 1, 3))
        merged[:, :2] = seg[change, :2]
        np.add.at(merged[:, 2], groups, seg[:, 2])
        seg = merged
    return seg


def align(
    data: MrclamData, dt: float = 0.1, start: float | None = None, duration: float | None = None
) -> AlignedRun:
    """Put a dataset on a fixed time grid.

    Parameters
    ----------
    data : MrclamData
    dt : float
        Grid step (s), > 0.
    start : float, optional
        Seconds after the latest first ground-truth stamp at which the grid begins (default 0).
    duration : float, optional
        Length of the grid (s); default up to the last odometry stamp of any robot.

    Returns
    -------
    AlignedRun
    """
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    N = data.n_robots
    t0 = max(float(g[0, 0]) for g in data.groundtruth) + (float(start) if start else 0.0)
    t_end = max(float(o[-1, 0]) for o in data.odometry if len(o))
    if duration is not None:
        if float(duration) <= 0.0:
            raise ValueError(f"duration must be > 0, got {duration!r}")
        t_end = min(t_end, t0 + float(duration))
    T = int(np.floor((t_end - t0) / dt)) + 1
    times = t0 + dt * np.arange(T)
    truth = np.stack([_interp_truth(g, times) for g in data.groundtruth], axis=1)
    segments = [[np.zeros((0, 3)) for _ in range(N)]]
    for k in range(1, T):
        segments.append([_segments(data.odometry[i], times[k - 1], times[k]) for i in range(N)])
    lm_index = {int(s): j for j, s in enumerate(data.landmark_ids)}
    rel_rows, lm_rows = [], []
    for i in range(N):
        m = data.measurements[i]
        m = m[(m[:, 0] > times[0] - dt) & (m[:, 0] <= times[-1])]
        step = np.clip(np.ceil((m[:, 0] - times[0]) / dt - 1e-9).astype(int), 0, T - 1)
        subj = m[:, 1].astype(int)
        is_robot = (subj >= 1) & (subj <= N) & (subj != i + 1)
        rel_rows.append(
            np.c_[step[is_robot], np.full(is_robot.sum(), i), subj[is_robot] - 1, m[is_robot, 2:4]]
        )
        is_lm = np.array([s in lm_index for s in subj], dtype=bool)
        lj = np.array([lm_index[s] for s in subj[is_lm]], dtype=float)
        lm_rows.append(np.c_[step[is_lm], np.full(is_lm.sum(), i), lj, m[is_lm, 2:4]])
    rel = _by_step(np.concatenate(rel_rows), T)
    lm = _by_step(np.concatenate(lm_rows), T)
    return AlignedRun(
        times=times, truth=truth, segments=segments, rel=rel, lm=lm, landmarks=data.landmarks
    )


def _by_step(rows: np.ndarray, T: int) -> list[np.ndarray]:
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    cuts = np.searchsorted(rows[:, 0], np.arange(T + 1))
    return [rows[cuts[k] : cuts[k + 1], 1:] for k in range(T)]


def sub_run(run: AlignedRun, k0: int, k1: int) -> AlignedRun:
    """Grid steps ``k0..k1`` (inclusive) of a run as a run of its own.

    Its step 0 is ``k0`` (where a filter starts, from the ground truth); the odometry and
    measurements of step ``k0`` itself (over ``[t_{k0-1}, t_{k0}]``) are left out.

    Parameters
    ----------
    run : AlignedRun
    k0, k1 : int
        ``0 <= k0 < k1 < len(run.times)``.

    Returns
    -------
    AlignedRun
    """
    T = len(run.times)
    if not (0 <= k0 < k1 < T):
        raise ValueError(f"need 0 <= k0 < k1 < {T}, got k0={k0!r}, k1={k1!r}")
    N = run.truth.shape[1]
    return AlignedRun(
        times=run.times[k0 : k1 + 1],
        truth=run.truth[k0 : k1 + 1],
        segments=[[np.zeros((0, 3)) for _ in range(N)]] + run.segments[k0 + 1 : k1 + 1],
        rel=[np.zeros((0, 4))] + run.rel[k0 + 1 : k1 + 1],
        lm=[np.zeros((0, 4))] + run.lm[k0 + 1 : k1 + 1],
        landmarks=run.landmarks,
    )


def dataset_name(folder: str | Path) -> str:
    """The name a dataset folder is labelled with: its own folder name (``Dataset6`` for
    ``.../mrclam/Dataset6``), resolved, so that ``.`` is named too."""
    p = Path(folder).expanduser().resolve()
    return p.name or str(p)
