"""Logs of a run on the arm: time, measured joint positions (velocities if logged) and joint torques.

A log has named columns: ``t`` (s), and per joint ``<joint>.position`` (rad or m),
``<joint>.effort`` (N m or N) and optionally ``<joint>.velocity``, the joint names being the
arm's (:func:`jaxarm.plants.joint_names`: a URDF's own, else joint1 .. jointn).  The torque
channel is declared: ``"applied"`` (measured, or commanded after the drive's saturation: what
the arm felt) or ``"commanded"`` (before saturation: the limit is applied to it when the arm is
simulated).  Formats: CSV with a header row, ``.npz`` with one array per column, and ROS 2 bags
(a ``.mcap`` or ``.db3`` file, or the bag's folder) through the optional ``rosbags`` package
(``pip install -e ".[ros]"``): a ``sensor_msgs/msg/JointState`` topic gives the time stamps, the
positions, the velocities and, unless an effort topic is named, the efforts; an effort topic is
another JointState topic or a ``std_msgs/msg/Float64MultiArray`` of commands in the arm's joint
order (a ros2_control forward command controller's), each sample taking the latest command at or
before its time stamp.

Every log is read whole and checked before anything is fitted; a bad one gets a one-line
ValueError naming the file, the column and the row (1 = the first data row): time stamps that
repeat, go back or leave a gap, sampling that is not uniform, a value that is not a finite
number, joints the arm does not have or columns missing, positions that cannot be radians, and
torques several times the arm's effort limits, positions past its joint limits, and velocities that
are not the positions' rate.
"""

from __future__ import annotations

import csv
import math
import os
import zipfile
from typing import NamedTuple, Optional, Sequence

import numpy as np

TORQUE_CHANNELS = ("applied", "commanded")
KINDS = ("position", "velocity", "effort")
MIN_SAMPLES = 20
UNIFORM_RTOL = 0.01  # sampling periods may differ from the median by 1 %
MAX_REVOLUTE = 4 * math.pi  # |q| beyond two turns is not a joint angle in radians
EFFORT_FACTOR = 3.0  # a torque beyond this many times the joint's effort limit is a unit error, not a peak
LIMIT_SLACK = 0.05  # positions may pass a joint limit by this share of its range (at least 0.05 rad or m)
RATE_RATIO = (0.8, 1.25)  # a logged velocity's least-squares ratio to the positions' rate must lie within this
MOVING_RATE = 0.05  # rad/s (or m/s) RMS: a joint slower than this has no rate to compare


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


BAG_EXTENSIONS = (".mcap", ".db3")
JOINT_STATE = "sensor_msgs/msg/JointState"
COMMANDS = "std_msgs/msg/Float64MultiArray"


def _is_bag(path: str) -> bool:
    return (os.path.splitext(path)[1].lower() in BAG_EXTENSIONS
            or os.path.isfile(os.path.join(path, "metadata.yaml")))


def _bag_columns(path: str, joints: Sequence[str], topic: Optional[str], effort_topic: Optional[str]) -> dict:
    """Columns t, <joint>.position/.velocity/.effort of a ROS 2 bag (see the module docstring)."""
    try:
        from pathlib import Path

        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ValueError(f"{path}: reading ROS 2 bags needs the rosbags package (pip install -e \".[ros]\")") from None
    try:
        reader = AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise ValueError(f"{path}: not a readable ROS 2 bag ({exc})") from None
    try:
        states = [c for c in reader.connections if c.msgtype == JOINT_STATE]
        if topic is not None:
            states = [c for c in states if c.topic == topic]
        topics = sorted({c.topic for c in states})
        if len(topics) != 1:
            found = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            what = f"no {JOINT_STATE} topic {topic!r}" if topic else (
                f"{len(topics)} {JOINT_STATE} topics; name one with --topic" if topics else f"no {JOINT_STATE} topic")
            raise ValueError(f"{path}: {what} (topics: {found})")
        efforts = None
        if effort_topic is not None:
            efforts = [c for c in reader.connections if c.topic == effort_topic]
            if not efforts or efforts[0].msgtype not in (JOINT_STATE, COMMANDS):
                raise ValueError(f"{path}: the effort topic {effort_topic!r} must be a {JOINT_STATE} or a "
                                 f"{COMMANDS} topic (topics: {sorted({c.topic for c in reader.connections})})")
        n = len(joints)
        t, received, q, v, e, have_v = [], [], [], [], [], True
        for k, (conn, stamp, raw) in enumerate(reader.messages(connections=states)):
            msg = reader.deserialize(raw, conn.msgtype)
            where = {name: i for i, name in enumerate(msg.name)}
            unknown = [name for name in msg.name if name not in joints]
            if unknown:
                raise ValueError(f"{path}: topic {topics[0]!r} message {k + 1} names joint {unknown[0]!r}, which the "
                                 f"arm does not have (its joints: {list(joints)})")
            missing = [j for j in joints if j not in where]
            if missing:
                raise ValueError(f"{path}: topic {topics[0]!r} message {k + 1} has no joint(s) {missing}")
            order = [where[j] for j in joints]
            t.append(_stamp(msg, stamp))
            received.append(stamp)
            q.append(np.asarray(msg.position, float)[order])
            have_v = have_v and len(msg.velocity) == len(msg.name)
            v.append(np.asarray(msg.velocity, float)[order] if have_v else np.zeros(n))
            if efforts is None:
                if len(msg.effort) != len(msg.name):
                    raise ValueError(f"{path}: topic {topics[0]!r} message {k + 1} has no efforts; name the command "
                                     "topic with --effort-topic")
                e.append(np.asarray(msg.effort, float)[order])
        if not t:
            raise ValueError(f"{path}: topic {topics[0]!r} has no messages")
        ns = np.asarray(t, np.int64)
        if efforts is not None:
            e = _held_commands(path, reader, efforts[0], joints, ns, np.asarray(received, np.int64))
        cols = {"t": (ns - ns[0]) * 1e-9}  # integer nanoseconds first: a float of epoch seconds keeps only 0.2 us
        for j, name in enumerate(joints):
            cols[f"{name}.position"] = np.asarray(q)[:, j]
            if have_v:
                cols[f"{name}.velocity"] = np.asarray(v)[:, j]
            cols[f"{name}.effort"] = np.asarray(e)[:, j]
        return cols
    finally:
        reader.close()


def _stamp(msg, received: int) -> int:
    """A message's time, integer nanoseconds: its header's stamp, else the bag's receive time."""
    ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
    return ns if ns > 0 else int(received)


def _held_commands(path, reader, conn, joints, stamped, received) -> np.ndarray:
    """The latest command at or before each joint state (integer ns): by the header stamps for a JointState
    effort topic, by the bag's receive times for a Float64MultiArray (it has no header)."""
    n = len(joints)
    times, values = [], []
    for k, (c, stamp, raw) in enumerate(reader.messages(connections=[conn])):
        msg = reader.deserialize(raw, c.msgtype)
        if c.msgtype == COMMANDS:
            data = np.asarray(msg.data, float)
            if data.shape != (n,):
                raise ValueError(f"{path}: topic {conn.topic!r} message {k + 1} holds {data.size} commands, the arm "
                                 f"has {n} joints")
            times.append(stamp)
        else:
            where = {name: i for i, name in enumerate(msg.name)}
            if any(j not in where for j in joints) or len(msg.effort) != len(msg.name):
                raise ValueError(f"{path}: topic {conn.topic!r} message {k + 1} lacks the efforts of {list(joints)}")
            data = np.asarray(msg.effort, float)[[where[j] for j in joints]]
            times.append(_stamp(msg, stamp))
        values.append(data)
    if not times:
        raise ValueError(f"{path}: topic {conn.topic!r} has no messages")
    t = received if conn.msgtype == COMMANDS else stamped
    k = np.searchsorted(np.asarray(times, np.int64), t, side="right") - 1
    if k[0] < 0:
        raise ValueError(f"{path}: topic {conn.topic!r}: no command at or before the first joint state; trim the "
                         "log's start")
    return np.asarray(values)[k]


def _columns(path: str, joints=(), topic=None, effort_topic=None) -> dict:
    if _is_bag(path):
        if not os.path.exists(path):
            raise ValueError(f"{path}: no such bag")
        return _bag_columns(path, joints, topic, effort_topic)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such log file")
    if ext == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                cols = {k: np.asarray(z[k]) for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # damaged, truncated or empty
            raise ValueError(f"{path}: not a readable .npz archive ({type(exc).__name__}: {exc or 'no data'})") from None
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
        raise ValueError(f"{path}: a log must be .csv, .npz or a ROS 2 bag (.mcap, .db3 or its folder) (got "
                         f"{ext or 'no extension'!r})")
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise ValueError(f"{path}: the file is empty")
    header = [h.strip() for h in rows[0]]
    for sep, word in ((";", "semicolons"), ("\t", "tabs"), ("|", "vertical bars")):
        if len(header) == 1 and sep in header[0]:
            raise ValueError(f"{path}: the header is one column holding {word} ({header[0][:60]!r}): the log must be "
                             "comma-separated, with decimal points (a spreadsheet's semicolon-and-decimal-comma "
                             "export is not read)")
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
             revolute: Optional[Sequence[bool]] = None, topic: Optional[str] = None,
             effort_topic: Optional[str] = None, lower=None, upper=None) -> Log:
    """Read and check the log at ``path`` for an arm with ``joints`` (names, in order).

    ``topic``, ``effort_topic``: for a ROS 2 bag, the JointState topic (needed only where the bag has
    several) and the topic of the efforts (default: the JointState's own).
    ``u_max``: the arm's torque (effort) limits (per joint; inf or None: unknown): a torque more than
    :data:`EFFORT_FACTOR` times its joint's is refused as a unit error; ``revolute``: which joints are revolute
    (their positions are checked to be radians; default all); ``lower``, ``upper``: the joints' position
    limits (per joint, -inf/inf or None: unknown), which the positions may pass by :data:`LIMIT_SLACK` of the
    range at most.  Logged velocities must be the positions' rate: their least-squares ratio to the
    differenced positions within :data:`RATE_RATIO` on every joint that moves."""
    if torque not in TORQUE_CHANNELS:
        raise ValueError(f"torque must be one of {list(TORQUE_CHANNELS)} (got {torque!r})")
    joints = tuple(joints)
    cols = _columns(path, joints, topic, effort_topic)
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
    for bound, side in ((lower, "lower"), (upper, "upper")):
        if bound is None:
            continue
        b = np.broadcast_to(np.asarray(bound, float), (n,))
        other = np.broadcast_to(np.asarray(upper if side == "lower" else lower, float) if (
            upper if side == "lower" else lower) is not None else np.full(n, np.nan), (n,))
        for j, name in enumerate(joints):
            if not math.isfinite(b[j]):
                continue
            span = abs(other[j] - b[j]) if math.isfinite(other[j]) else 0.0
            slack = max(LIMIT_SLACK * span, 0.05)
            past = (b[j] - q[:, j]) if side == "lower" else (q[:, j] - b[j])
            r = int(np.argmax(past))
            if past[r] > slack:
                unit = "rad" if revolute[j] else "m"
                raise ValueError(f"{path}: column {name + '.position'!r} row {r + 1}: {float(q[r, j]):.9g} is "
                                 f"{float(past[r]):.3g} {unit} past the joint's {side} limit {b[j]:g} {unit} "
                                 f"(positions in {'radians' if revolute[j] else 'metres'}, about the arm's zero: "
                                 "were they logged in degrees, or with another zero?)")
    if u_max is not None:
        lim = np.broadcast_to(np.asarray(u_max, float), (n,))
        for j, name in enumerate(joints):
            if math.isfinite(lim[j]) and np.max(np.abs(tau[:, j])) > EFFORT_FACTOR * lim[j]:
                r = int(np.argmax(np.abs(tau[:, j])))
                raise ValueError(f"{path}: column {name + '.effort'!r} row {r + 1}: {float(tau[r, j]):.9g} is more "
                                 f"than {EFFORT_FACTOR:g} times the joint's effort limit {lim[j]:g} (wrong unit, a "
                                 "motor-side torque, or a current without its torque constant?)")
    if qdot is not None:
        rate = np.gradient(q, T, axis=0)
        k = 5  # a centred moving mean over five samples: the ratio is of the motion, not of the noise
        rate = np.stack([np.convolve(rate[:, j], np.ones(k) / k, mode="same") for j in range(n)], 1)[k:-k]
        v = qdot[k:-k]
        for j, name in enumerate(joints):
            if v.shape[0] < 3 or np.sqrt(np.mean(rate[:, j] ** 2)) < MOVING_RATE:
                continue
            ratio = float(v[:, j] @ rate[:, j]) / max(float(v[:, j] @ v[:, j]), 1e-300)
            if not RATE_RATIO[0] <= ratio <= RATE_RATIO[1]:
                raise ValueError(f"{path}: column {name + '.velocity'!r}: the positions' rate is {ratio:.4g} times "
                                 f"the logged velocity (accepted {RATE_RATIO[0]:g} to {RATE_RATIO[1]:g}); the two "
                                 "are in different units (degrees/s against rad? rpm? a motor-side velocity?)")
    return Log(path, t - t[0], q, qdot, tau, joints, torque)


def prefix(logs, L, delay, segments):
    """Every log cut to its first segments of L samples (delay samples more), ``segments`` in all shared among
    the logs (at least one each, so a payload log's parameters are seen too), or None where the logs hold no
    more than that."""
    total = sum((lg.samples - delay) // L for lg in logs)
    if total <= segments:
        return None
    per = max(1, segments // len(logs))
    out = []
    for lg in logs:
        N = max(1, min(per, (lg.samples - delay) // L)) * L + delay
        out.append(lg._replace(t=lg.t[:N], q=lg.q[:N], qdot=None if lg.qdot is None else lg.qdot[:N], tau=lg.tau[:N]))
    return out
