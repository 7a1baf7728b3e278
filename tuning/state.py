"""The tuner's loop state and its checkpoint: named types, saved and loaded by one function each.

:class:`RunState` is everything a run carries from one step to the next;
:func:`save` writes it to one ``.npz`` (the arrays as arrays, the rest as JSON
metadata) and :func:`load` reads it back, refusing a checkpoint of another
configuration (``key``: the configuration's hash) or a damaged one.  The
file's layout is the one earlier versions wrote, so their checkpoints resume.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional, Union

import jax
import numpy as np

from jaxarm.distributed import is_writer, to_host
from tuning import io


@dataclass
class Best:
    """The best gains so far: those meeting the constraints before any that do not, then the lowest cost (among
    gains that meet none, the lowest objective: the cost with the constraints' penalty, so that the least
    violation wins, not an unstable loop whose clipped torques happen to track well)."""

    cost: float
    theta: np.ndarray
    start: Optional[int]  # None: found by the polish
    iteration: Union[int, str]  # "polish": found by the polish
    feasible: bool
    objective: Optional[float] = None  # the penalised objective, what ranks gains that do not meet the constraints

    def rank(self) -> tuple:
        return (self.feasible, -(self.cost if self.feasible or self.objective is None else self.objective))

    def beats(self, other: Optional["Best"]) -> bool:
        return other is None or self.rank() > other.rank()

    def to_meta(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "theta"}


@dataclass
class RunState:
    """The loop state of a tuning run (``thetas`` and ``opt_state`` are arrays, the rest plain values)."""

    thetas: Any  # (starts, P) log-gains
    opt_state: Any  # the optimiser's state pytree
    best: Best
    mode: str  # the gradient mode that runs
    history: dict
    timings: dict = field(default_factory=dict)  # grad_mode auto: each mode's step time
    iteration: int = 0
    elapsed: float = 0.0  # optimisation seconds so far, over every resumed part
    explore_s: float = 0.0
    stalled_at: Optional[int] = None  # the step after which the steps stalled (polish then takes over)


_ARRAYS = ("thetas", "opt_state", "best")  # the fields whose arrays go to the .npz as arrays


def save(path: str, state: RunState, key: str) -> None:
    """Write ``state`` with the configuration hash ``key`` (every process gathers it, the writer writes)."""
    leaves = to_host(jax.tree.leaves(state.opt_state))
    meta = {f.name: getattr(state, f.name) for f in dataclasses.fields(RunState) if f.name not in _ARRAYS}
    meta["best"] = state.best.to_meta()
    meta["config_hash"] = key
    arrays = {"thetas": to_host(state.thetas), "best_theta": np.asarray(state.best.theta),
              **{f"opt_state_{i}": x for i, x in enumerate(leaves)}}
    if is_writer():
        io.write_checkpoint(path, meta, arrays)


def load(path: str, key: str, opt_state_like, what: str) -> RunState:
    """The state saved in ``path``; ValueError (naming ``what``, the folder option) if it is of another
    configuration than ``key`` or damaged.  ``opt_state_like``: an optimiser state of the right structure."""
    meta, arrays = io.read_checkpoint(path)
    if meta.get("config_hash") != key:
        raise ValueError(f"{what} holds a checkpoint of a different configuration; "
                         "use --fresh to discard it or choose another --out")
    leaves, treedef = jax.tree.flatten(opt_state_like)
    try:
        opt_leaves = [arrays[f"opt_state_{i}"] for i in range(len(leaves))]
        if [a.shape for a in opt_leaves] != [np.shape(x) for x in leaves]:
            raise KeyError("optimiser state of another shape")
        plain = {f.name: meta[f.name] for f in dataclasses.fields(RunState)
                 if f.name not in _ARRAYS and (f.name in meta or f.default is dataclasses.MISSING)}
        return RunState(thetas=arrays["thetas"], opt_state=jax.tree.unflatten(treedef, opt_leaves),
                        best=Best(theta=arrays["best_theta"], **meta["best"]), **plain)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{what}: the checkpoint {path!r} is damaged ({exc}); rerun with --fresh to start "
                         "over") from None
