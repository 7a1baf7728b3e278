"""Logs of a run on the arm: time, measured joint positions (velocities if logged) and joint torques.

A log has named columns: ``t`` (s), and per joint ``<joint>.position`` (rad or m),
``<joint>.effort`` (N m or N) and optionally ``<joint>.velocity``, the joint names being the
arm's (:func:`jaxarm.plants.joint_names`: a URDF's own, else joint1 .. jointn).  The torque
channel is declared: ``"applied"`` (measured, or commanded after the drive's saturation: what
the arm felt) or ``"commanded"`` (before saturation: the limit is applied to it when the arm is
simulated).  Formats: CSV with a header row, and ``.npz`` with one array per column.

Every log is read whole and checked before anything is fitted; a bad one gets a one-line
ValueError naming the file, the column and the row (1 = the first data row): time stamps that
repeat, go back or leave a gap, sampling that is not uniform, a value that is not a finite
number, joints the arm does not have or columns missing, positions that cannot be radians, and
torques a hundred times the arm's limits.
"""

from __future__ import annotations

import csv
import math
import os
from typing import NamedTuple, Optional, Sequence

import numpy as np

TORQUE_CHANNELS = ("applied", "commanded")
KINDS = ("position", "velocity", "effort")
MIN_SAMPLES = 20
UNIFORM_RTOL = 0.01  # sampling periods may differ from the median by 1 %
MAX_REVOLUTE = 4 * math.pi  # |q| beyond two turns is not a joint angle in radians


class Log(NamedTuple):
    """One run, on a uniform grid of period ``T``: arrays (N,), (N, n), (N, n) or None, (N, n)."""

    path: str
    t: np.ndarray
    q: np.ndarray
    qdot: Optional[np.ndarray]
    tau: np.ndarray
    joints: tuple
    torque: str  # one of TORQUE_CHANNELS

    @property
    def T(self) -> float:
        return float(np.median(np.diff(self.t)))

    @property
    def samples(self) -> int:
        return self.t.shape[0]


def _columns(path: str) -> dict:
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such log file")
    if ext == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                cols = {k: np.asarray(z[k]) for k in z.files}
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable .npz archive ({exc})") from None
        for k, v in cols.items():
            if v.ndim != 1:
                raise ValueError(f"{path}: column {k!r} must be one-dimensional (got shape {v.shape})")
            if not np.issubdtype(v.dtype, np.number):
                raise ValueError(f"{path}: column {k!r} must hold numbers (got dtype {v.dtype})")
        lengths = {len(v) for v in cols.values()}
        if len(lengths) > 1:
            raise ValueError(f"{path}: the columns differ in length ({sorted(lengths)})")
        return {k: v.astype(float) for k, v in cols.items()}
    if ext != ".csv":
        raise ValueError(f"{path}: a log must be .csv or .npz (got {ext or 'no extension'!r})")
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise ValueError(f"{path}: the file is empty")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ValueError(f"{path}: column(s) {dup} appear twice in the header")
    data = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:], start=1):
        if len(row) != len(header):
            raise ValueError(f"{path}: row {r} has {len(row)} fields, the header {len(header)}")
        for c, text in enumerate(row):
            try:
                data[r - 1, c] = float(text)
            except ValueError:
                raise ValueError(f"{path}: column {header[c]!r} row {r}: {text!r} is not a number") from None
    return {h: data[:, c] for c, h in enumerate(header)}


def read_log(path: str, joints: Sequence[str], *, torque: str = "applied", u_max=None,
             revolute: Optional[Sequence[bool]] = None) -> Log:
    """Read and check the log at ``path`` for an arm with ``joints`` (names, in order).

    ``u_max``: the arm's torque limits (per joint; inf or None: unknown), against which torques are
    checked for plausibility; ``revolute``: which joints are revolute (their positions are checked to be
    radians; default all)."""
    if torque not in TORQUE_CHANNELS:
        raise ValueError(f"torque must be one of {list(TORQUE_CHANNELS)} (got {torque!r})")
    cols = _columns(path)
    joints = tuple(joints)
    n = len(joints)
    tcol = "t" if "t" in cols else "time" if "time" in cols else None
    if tcol is None:
        raise ValueError(f"{path}: no time column 't' (columns: {sorted(cols)})")
    named = {}
    for k in cols:
        if k == tcol:
            continue
        joint, _, kind = k.rpartition(".")
        if kind not in KINDS or not joint:
            raise ValueError(f"{path}: column {k!r} is not t or <joint>.{{{', '.join(KINDS)}}}")
        if joint not in joints:
            raise ValueError(f"{path}: column {k!r} names joint {joint!r}, which the arm does not have "
                             f"(its joints: {list(joints)})")
        named[(joint, kind)] = k
    for kind in ("position", "effort"):
        missing = [f"{j}.{kind}" for j in joints if (j, kind) not in named]
        if missing:
            raise ValueError(f"{path}: column(s) {missing} missing (a log needs t, <joint>.position and "
                             "<joint>.effort for every joint of the arm)")
    has_v = [(j, "velocity") in named for j in joints]
    if any(has_v) and not all(has_v):
        raise ValueError(f"{path}: velocity columns for some joints only ("
                         f"{[j for j, h in zip(joints, has_v) if not h]} missing): log all or none")
    for k, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"{path}: column {k!r} row {bad[0] + 1}: {float(v[bad[0]])!r} is not a finite number")
    t = cols[tcol]
    if t.shape[0] < MIN_SAMPLES:
        raise ValueError(f"{path}: {t.shape[0]} rows; a log needs at least {MIN_SAMPLES}")
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = back[0] + 1
        what = "repeats" if dt[back[0]] == 0 else "goes back from"
        raise ValueError(f"{path}: column {tcol!r} row {i + 1}: the time stamp {float(t[i]):.9g} {what} the "
                         f"previous one {float(t[i - 1]):.9g} (time stamps must increase)")
    T = float(np.median(dt))
    gap = np.flatnonzero(dt > 1.5 * T)
    if gap.size:
        i = gap[0] + 1
        raise ValueError(f"{path}: column {tcol!r} row {i + 1}: a gap of {dt[gap[0]]:.6g} s after "
                         f"{float(t[i - 1]):.9g} (the sampling period is {T:.6g} s); split the log at the gap")
    uneven = np.flatnonzero(np.abs(dt - T) > UNIFORM_RTOL * T)
    if uneven.size:
        i = uneven[0] + 1
        raise ValueError(f"{path}: column {tcol!r} row {i + 1}: a sampling period of {dt[uneven[0]]:.6g} s, "
                         f"{UNIFORM_RTOL:.0%} or more off the median {T:.6g} s (a log is sampled at the control "
                         "rate)")
    q = np.stack([cols[named[(j, "position")]] for j in joints], 1)
    tau = np.stack([cols[named[(j, "effort")]] for j in joints], 1)
    qdot = np.stack([cols[named[(j, "velocity")]] for j in joints], 1) if all(has_v) else None
    revolute = [True] * n if revolute is None else list(revolute)
    for j, name in enumerate(joints):
        if revolute[j] and np.max(np.abs(q[:, j])) > MAX_REVOLUTE:
            r = int(np.argmax(np.abs(q[:, j])))
            raise ValueError(f"{path}: column {name + '.position'!r} row {r + 1}: {float(q[r, j]):.9g} is more than "
                             "two turns from zero; positions must be in radians (were they logged in degrees?)")
    if u_max is not None:
        lim = np.broadcast_to(np.asarray(u_max, float), (n,))
        for j, name in enumerate(joints):
            if math.isfinite(lim[j]) and np.max(np.abs(tau[:, j])) > 100 * lim[j]:
                r = int(np.argmax(np.abs(tau[:, j])))
                raise ValueError(f"{path}: column {name + '.effort'!r} row {r + 1}: {float(tau[r, j]):.9g} is more "
                                 f"than 100 times the joint's limit {lim[j]:g} (wrong unit, or a current without its "
                                 "torque constant?)")
    return Log(path, t - t[0], q, qdot, tau, joints, torque)
