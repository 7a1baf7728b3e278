"""The tuning run's configuration: the dataclass of :data:`tuning.options.OPTIONS`, its checks, TOML in and out.

:class:`TuneConfig` has one field per declared option.  ``config.toml``
written beside the results has one table per section (``[loop]``,
``[sensor]``, ...) and the scenario tables as ``[[scenarios]]``; it repeats
the run exactly.  Former names and flat (section-less) TOML keys are read
with a :class:`~tuning.options.DeprecatedOption` warning.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
import tomllib
from typing import Any

from tuning import arms
from tuning.arms import ARM_KEYS
from tuning.options import (
    ALSO_TUNE, BY_NAME, OPTIONS, RENAMED, SECTIONS, canonical, check_value, deprecated, from_word, to_word,
)
from jaxarm.laws import LAWS
from tuning.build import TARGET_LAWS
from tuning.scenarios import validate_scenarios

# the plain tracking problem: the configured loop only, no margin or noise constraints, no torque-variation term
PLAIN = dict(scenario_set="nominal", min_gain_margin=0.0, min_delay_margin=0, max_noise_step=0.0, tv_weight=0.0,
             max_chatter=1.0, min_disk_margin=0.0, max_overshoot=float("inf"))
MAX_STEPS = 10**7  # plant steps per rollout
FLOAT32_MAX = 3.4028234663852886e38
_FORMER = {new: old for old, new in RENAMED.items()}


class _Config:
    """The methods of :class:`TuneConfig` (its fields come from the declarations)."""

    def __post_init__(self):
        missing = [k for k in ARM_KEYS if getattr(self, k) is None]
        if missing:
            try:
                base = arms.defaults(self.arm, self.tip)
            except (ValueError, TypeError):  # validate() names the bad arm
                base = arms.defaults(arms.BOOK)
            for k in missing:
                setattr(self, k, list(base[k]))
                if k in ("kp", "kv", "ki") and self.per_joint is False and len(base[k]) > 1:
                    setattr(self, k, [min(base[k])])  # one set for all joints: the lightest joint's
        if isinstance(self.scenarios, list):  # former names in scenario tables
            self.scenarios = [{canonical(k, f"scenarios[{i}]"): v for k, v in t.items()} if isinstance(t, dict)
                              else t for i, t in enumerate(self.scenarios)]

    def __getattr__(self, name):  # only reached for names that are not fields
        if name in RENAMED:
            deprecated(f"TuneConfig.{name} is now TuneConfig.{RENAMED[name]}")
            return getattr(self, RENAMED[name])
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def n_joints(self) -> int:
        return arms.n_joints(self.arm, self.tip)

    def validate(self):
        """Check every field; raises ValueError naming the field and its accepted range."""
        for o in OPTIONS:  # kind, range and choices of each option
            check_value(o, getattr(self, o.name))
        arms.check_name(self.arm)
        n = self.n_joints
        book = self.arm == arms.BOOK
        per_joint = (1, n) if n != 1 else (1,)
        lengths = {"joints": per_joint, "joints_or_empty": per_joint if book else (0,) + per_joint,
                   "state_or_empty": (0, 2 * n), "empty_or_joints": (0,) + per_joint}
        for o in OPTIONS:
            if o.kind == "vector":
                ok = lengths[o.length] if isinstance(o.length, str) else o.length if isinstance(o.length, tuple) else (o.length,)
                v = getattr(self, o.name)
                if len(v) not in ok:
                    raise ValueError(f"{o.name} must be a list of {' or '.join(map(str, ok))} numbers (got {v!r})")
        self._cross_checks(n, book)
        return self

    def _cross_checks(self, n, book):
        """The checks that involve more than one option."""
        if not book:
            for name in ("m1", "m2", "a1", "a2", "g"):
                if getattr(self, name) != BY_NAME[name].default:
                    raise ValueError(f"{name} applies to arm 'two_link' only (the book's arm); arm {self.arm!r} "
                                     "takes its links from its model (scale them with mass_scale)")
        if book:
            last = self.m2 * self.mass_scale
        elif arms.closed_form(self.arm):  # another closed form checks its own masses when it is built
            last = math.inf
        else:
            last = float(arms.load(self.arm, self.tip).mass[-1]) * self.mass_scale
        if not -last < self.payload < math.inf:
            raise ValueError(f"payload must be in (-m_last, inf) = ({-last:g}, inf) kg, m_last the last link's mass "
                             f"(got {self.payload!r})")
        if arms.closed_form(self.arm) and (self.payload_com or self.payload_inertia):
            raise ValueError("payload_com and payload_inertia apply to a URDF or bundled arm; a closed form "
                             f"({self.arm!r}) carries its payload as a point mass at the tip")
        if self.payload_inertia:
            import numpy as np

            if self.payload < 0:
                raise ValueError("payload_inertia is per kg of payload, so payload must be in [0, inf) kg with it "
                                 f"(got payload {self.payload!r})")

            xx, xy, xz, yy, yz, zz = self.payload_inertia
            w = np.linalg.eigvalsh(np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]))
            tol = 1e-9 * max(float(np.sum(np.abs(w))), 1e-300)
            if w[0] < -tol or w[0] + w[1] < w[2] - tol:
                raise ValueError("payload_inertia must be a physical inertia (positive semi-definite, principal "
                                 f"moments satisfying the triangle inequality; got {self.payload_inertia!r})")
        if book and self.coulomb_model != "tanh":
            raise ValueError("coulomb_model applies to a URDF or bundled arm; the book's arm (two_link) has fc "
                             "tanh(q'/0.01) only")
        if book and self.armature:
            raise ValueError("armature applies to a URDF or bundled arm; the book's arm (two_link) has none")
        target = {"control_toolbox": ("ros2_pid",), "ros2_antiwindup": ("ros2_pid",),
                  "i_clamp": ("ros2_pid", "gazebo_pid")}
        for name, laws in target.items():
            if getattr(self, name) != BY_NAME[name].default and self.law not in laws:
                raise ValueError(f"{name} applies to law {' or '.join(laws)} only (got law {self.law!r})")
        if self.gain_schedule and self.routh:
            raise ValueError("routh keeps the base ki below the decoupled joint's bound; a gain_schedule moves ki "
                             "over the workspace, where the margin constraints guard it: use one of them")
        if self.law in TARGET_LAWS and self.antiwindup != "none":
            raise ValueError(f"antiwindup applies to jaxarm's own laws; {self.law!r} is another controller's law "
                             + ("with its own (ros2_antiwindup)" if self.law == "ros2_pid" else "as it runs there"))
        if self.ros2_antiwindup != "none" and self.control_toolbox != "current":
            raise ValueError(f"ros2_antiwindup {self.ros2_antiwindup!r} is a strategy of control_toolbox 'current' "
                             f"(got control_toolbox {self.control_toolbox!r})")
        if self.rate_noise_std > 0 and self.velocity == "difference":
            raise ValueError("rate_noise_std applies to a measured rate; velocity 'difference' has none")
        if 0 < self.explore < self.starts:
            raise ValueError(f"explore must be 'off' (no exploration) or at least starts = {self.starts} "
                             f"(got {self.explore})")
        if self.optimizer == "lm" and self.grad_mode == "reverse":
            raise ValueError("grad_mode 'reverse' applies to the optax optimisers; optimizer 'lm' builds its "
                             "Jacobian in forward mode (use grad_mode forward or auto)")
        if self.optimizer == "lm" and self.cost not in ("mse", "ise"):
            raise ValueError(f"optimizer 'lm' needs a sum-of-squares cost, 'mse' or 'ise' (got cost {self.cost!r}); "
                             "use optimizer adam for it")
        ratio = self.control_period / self.dt
        if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1) or round(ratio) < 1:
            raise ValueError(f"dt must divide control_period a whole number of times (>= 1) "
                             f"(got dt={self.dt:g}, control_period={self.control_period:g}, ratio {ratio:.6g})")
        samples = self.duration / self.control_period
        if abs(samples - round(samples)) > 1e-9 * max(samples, 1) or round(samples) < 1:
            raise ValueError(f"duration must be a whole number (>= 1) of control periods "
                             f"(got duration={self.duration:g}, control_period={self.control_period:g})")
        if self.duration / self.dt > MAX_STEPS:
            raise ValueError(f"dt must leave at most {MAX_STEPS:.0e} plant steps per rollout (got duration/dt = "
                             f"{self.duration / self.dt:.3g}); use dt >= {self.duration / MAX_STEPS:g}")
        w = self.cost_window
        if not (0 <= w[0] < w[1]):
            raise ValueError(f"cost_window must satisfy 0 <= start < end (got {w})")
        first_step = math.ceil(w[0] / self.dt - 1e-9)
        if w[0] >= self.duration or first_step * self.dt >= w[1]:
            raise ValueError(f"cost_window must hold at least one plant step of the duration [0, {self.duration:g}) "
                             f"s (got {w})")
        for name in self.also_tune:
            key, value = ALSO_TUNE[name]
            if getattr(self, key) != value:
                raise ValueError(f"also_tune {name!r} needs {key} {value!r} (got {key} {getattr(self, key)!r})")
        if self.routh and not LAWS[self.law].integrating:
            raise ValueError(f"routh bounds ki, and law {self.law!r} has no integral term: drop routh or "
                             "choose an integrating law")
        if not self.float64:  # what float32 cannot hold would become inf only after the whole run
            for o in OPTIONS:
                if not o.f32:
                    continue
                v = getattr(self, o.name)
                for x in (v if isinstance(v, list) else [v]):
                    if math.isfinite(x) and abs(x) > FLOAT32_MAX:
                        raise ValueError(f"{o.name} = {x:g} overflows float32 (|x| <= {FLOAT32_MAX:.3g}); "
                                         "use float64 or a smaller value")
        if not self.out:
            raise ValueError("out must be a folder path")
        if self.scenarios:
            validate_scenarios(self.scenarios, self)

    def to_dict(self) -> dict:
        """Every field, by name (flat: the Python form; :func:`to_toml` writes the sections)."""
        return dataclasses.asdict(self)

    def legacy_dict(self) -> dict:
        """:meth:`to_dict` under the names before the renaming, without the options added since that are at
        the value that means what their absence meant (``Option.absent``, else the default): the checkpoints'
        resume key is made of it, so earlier checkpoints resume, and a changed default does not resume a run
        made under the former one."""
        later = {o.name for o in OPTIONS
                 if o.since and getattr(self, o.name) == (o.default if o.absent is None else o.absent)}
        d = {_FORMER.get(k, k): v for k, v in self.to_dict().items() if k not in later}
        if d.get("max_noise_step") == "auto":
            d["max_noise_step"] = -1.0  # how "auto" was held when it became the default: its runs still resume
        d["scenarios"] = [{_FORMER.get(k, k): v for k, v in t.items()} for t in d["scenarios"]]
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "config"):
        """A configuration from a dict: flat keys or one table per section, current or former names,
        words ("off"), and "inf" as JSON writes it."""
        flat = {}
        for k, v in d.items():
            if k in SECTIONS and isinstance(v, dict):
                for name, x in v.items():
                    name = canonical(name, f"{source} [{k}]")
                    if name in BY_NAME and BY_NAME[name].section != k:
                        raise ValueError(f"{source}: {name!r} belongs in [{BY_NAME[name].section}], not [{k}]")
                    if name not in BY_NAME:
                        known = sorted(o.name for o in OPTIONS if o.section == k)
                        raise ValueError(f"{source}: unknown key {name!r} in [{k}]; its keys are {known}")
                    flat[name] = x
            else:
                flat[canonical(k, source)] = v
        unknown = sorted(set(flat) - set(BY_NAME))
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; the sections are {list(SECTIONS)} and their keys "
                             f"{sorted(BY_NAME)}")
        vals = {}
        for k, v in flat.items():
            o = BY_NAME[k]
            v = from_word(o, v)
            if o.kind == "vector" and isinstance(v, (int, float)) and not isinstance(v, bool):
                v = [v]
            if o.kind == "float" and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if o.kind == "vector" and isinstance(v, list):
                v = [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in v]
            vals[k] = v
        return cls(**vals)

    @classmethod
    def from_toml(cls, path: str):
        try:
            with open(path, "rb") as f:
                d = tomllib.load(f)
        except FileNotFoundError:
            raise ValueError(f"config file {path!r} does not exist") from None
        except IsADirectoryError:
            raise ValueError(f"config file {path!r} is a directory, not a TOML file") from None
        except OSError as exc:
            raise ValueError(f"config file {path!r} cannot be read: {exc.strerror or exc}") from None
        except UnicodeDecodeError:
            raise ValueError(f"config file {path!r} is not valid TOML: not UTF-8 text") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"config file {path!r} is not valid TOML: {exc}") from None
        # (a table of another name is no key outside a section: from_dict refuses it, naming it)
        flat = sorted(k for k, v in d.items() if k != "scenarios" and not isinstance(v, dict))
        if flat:
            shown = ", ".join(flat[:3]) + (f" and {len(flat) - 3} more" if len(flat) > 3 else "")
            deprecated(f"config file {path!r}: keys outside a section ({shown}) are read as before; put each in "
                       f"its table ([{'], ['.join(SECTIONS)}]), as config.toml is written")
        return cls.from_dict(d, source=f"config file {path!r}")


def _field(o):
    return (o.name, Any, dataclasses.field(default_factory=lambda d=o.default: copy.deepcopy(d)))


TuneConfig = dataclasses.make_dataclass("TuneConfig", [_field(o) for o in OPTIONS], bases=(_Config,))
TuneConfig.__module__ = __name__
_generated_init = TuneConfig.__init__


def _init(self, **fields):
    _generated_init(self, **{canonical(k, "TuneConfig"): v for k, v in fields.items()})


_init.__signature__ = inspect.signature(_generated_init)
TuneConfig.__init__ = _init
TuneConfig.__doc__ = ("One tuning run: a field per option of :data:`tuning.options.OPTIONS` (their defaults, "
                      "ranges and help are declared there); :meth:`validate` checks them all.")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").isalnum() else _toml_value(k)


def to_toml(cfg, **overrides) -> str:
    """The configuration as TOML, one table per section, without ``out`` (so a repeat names its own
    folder), with ``overrides``; values that have a word ("off") are written as the word."""
    d = {**cfg.to_dict(), **overrides}
    d.pop("out")
    parts = []
    for section in SECTIONS:
        rows = [f"{o.name} = {_toml_value(to_word(o, d[o.name]))}\n" for o in OPTIONS
                if o.section == section and o.name in d and o.kind != "tables"]
        if rows:
            parts.append(f"[{section}]\n" + "".join(rows))
    for table in d["scenarios"]:
        parts.append("[[scenarios]]\n" + "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in table.items()))
    return "\n".join(parts)
