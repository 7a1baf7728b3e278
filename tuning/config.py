"""The tuning run's configuration: defaults, validation, TOML in and out.

Every field can come from the command line or from a TOML file with the same
keys; ``config.toml`` written beside the results repeats the run exactly.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from typing import Any

from jaxarm.antiwindup import SCHEMES
from tuning import arms
from tuning.arms import ARM_KEYS
from jaxarm.actuator import SATURATIONS
from jaxarm.laws import LAWS
from jaxarm.sensors import VELOCITY_SOURCES
from tuning.costs import ERROR_TERMS
from tuning.scenarios import AGGREGATES, validate_scenarios

SCENARIO_SETS = ("default", "nominal")
# law parameters that can be tuned with the gains, and the setting each belongs to
ALSO_TUNE = {"tracking_time": ("antiwindup", "back_calculation"), "alpha": ("antiwindup", "observer_polynomial"),
             "N": ("law", "digital_pid")}
# the plain tracking problem: the configured loop only, no margin constraints, no torque-variation term
PLAIN = dict(scenario_set="nominal", min_gain_margin=0.0, min_delay_margin=0, tv_weight=0.0, max_chatter=1.0)

TRAJECTORIES = ("sinusoid", "book", "setpoint", "quintic")  # "book" = the sinusoid with the book's parameters
OPTIMIZERS = ("lm", "adam", "adamw", "sgd", "rmsprop")  # lm: tuning.lm (Levenberg-Marquardt)
SCHEDULES = ("constant", "cosine", "exponential")
GRAD_MODES = ("auto", "forward", "reverse")
SATURATION_MODELS = SATURATIONS  # the training saturation models: the simulator's own
LR_MAX = 10.0
SPREAD_MAX = 5.0
MAX_DELAY = 1000
MAX_ITERATIONS = 10**6
MAX_STARTS = 65536
MAX_EXPLORE = 10**6
MAX_STEPS = 10**7  # plant steps per rollout
FLOAT32_MAX = 3.4028234663852886e38
FLOAT32_CHECKED = ("kp", "kv", "ki", "u_max", "disturbance", "target", "x0", "amplitude", "offset", "phase",
                   "m1", "m2", "a1", "a2", "g", "mass_scale", "payload", "fv", "rate_limit", "chatter_jump", "effort_weight",
                   "torque_weight", "quantum", "noise", "rate_noise")


@dataclass
class TuneConfig:
    # problem
    law: str = "classical_pid"
    antiwindup: str = "none"
    tracking_time: float = 0.05  # back_calculation T_t (s)
    alpha: float = 0.9  # observer_polynomial pole
    also_tune: list = field(default_factory=list)  # law parameters tuned with the gains: tracking_time, alpha, N
    trajectory: str = "sinusoid"
    amplitude: list = None  # sinusoid, rad (the book's 0.1, 0.1)
    period: float = 2.0  # sinusoid period, s
    phase: list = None  # sinusoid phase, rad (the book's 0, pi/2)
    offset: list = None  # sinusoid centre and start of setpoint/quintic moves, rad (the arm's home pose)
    target: list = None  # setpoint/quintic end point (rad)
    move_time: float = 1.0  # quintic duration (s)
    x0: list = None  # (q, qdot); [] = start on the trajectory (the book: q1 = 0.1 off it)
    horizon: float = 10.0
    control_period: float = 1e-3  # T: the law runs every T (the book's 1 kHz loop)
    dt: float = 1e-3  # RK4 step of the plant, a whole divisor of T
    u_max: list = None  # per joint, N m (the book's 35; a model's published limits; else inf)
    disturbance: list = None  # constant tau_d (N m)
    # plant: "two_link" (the book's arm, Example 3.2-2, point masses at the link ends), a bundled
    # model or a URDF file (tuning.arms); the keys None above take the arm's defaults
    arm: str = "two_link"
    tip: str = ""  # URDF arm: the link that ends the chain (its frame holds the payload); "" = where it ends
    m1: float = 1.0  # kg (two_link only)
    m2: float = 1.0  # kg
    a1: float = 1.0  # m
    a2: float = 1.0  # m
    g: float = 9.8  # m/s^2
    mass_scale: float = 1.0  # factor on every link mass (and inertia)
    payload: float = 0.0  # kg at the end of the last link (may be negative, down to minus that link's mass)
    fv: list = None  # viscous friction, N m s/rad; [] = the model's own
    # sensors (what the law measures)
    quantum: float = 0.0  # encoder resolution, rad; 0 = exact
    noise: float = 0.0  # std of position noise, rad
    rate_noise: float = 0.0  # std of measured-rate noise, rad/s
    delay: int = 0  # measurement delay, whole control periods
    velocity: str = "measured"  # or "difference": rate from filtered differences of positions
    rate_pole: float = 0.0  # pole of the difference filter, [0, 1)
    noise_seed: int = 0  # jax.random key of the sensor noise
    # actuator beyond the clip
    rate_limit: float = math.inf  # |du/dt| bound, N m/s; inf = none
    lag: float = 0.0  # first-order lag time constant, s; 0 = none
    chatter_jump: float = 0.0  # jump of the applied torque counted as chatter, N m; 0 = half the limit
    # robust, constrained tuning
    scenario_set: str = "default"  # "default": the book problem's robust set; "nominal": the configured loop only
    scenarios: list = field(default_factory=list)  # tables replacing scenario_set (TOML [[scenarios]])
    aggregate: str = "mean"  # over the scenarios: mean, worst or cvar
    cvar_alpha: float = 0.5
    min_gain_margin: float = 2.0  # every scenario's sampled loop; 0 = no constraint
    min_delay_margin: int = 1  # extra samples of delay every scenario's loop tolerates; 0 = stable only
    margin_weight: float = 10.0  # weight of the margin penalty in the training objective
    tv_weight: float = 1e-8  # times the applied torque's variation (N m/s, summed over joints)
    max_chatter: float = 0.01  # a result may have at most this share of chattering samples in any scenario
    # cost
    cost: str = "mse"
    window: list = field(default_factory=lambda: [0.0, math.inf])
    effort_weight: float = 0.0
    torque_weight: float = 0.0
    # gains
    kp: list = field(default_factory=lambda: [2500.0])
    kv: list = field(default_factory=lambda: [100.0])
    ki: list = field(default_factory=lambda: [1000.0])
    per_joint: bool = True  # each joint its own gains (False: one kp, kv, ki for both)
    routh: bool = False
    # optimiser
    optimizer: str = "lm"  # Levenberg-Marquardt on the residuals; or an optax first-order method
    lr: float = 0.1  # optax methods only
    iterations: int = 20
    clip: float = 1.0  # optax methods: gradient-norm clip; lm: longest step (log-gain units)
    schedule: str = "cosine"  # optax methods only
    starts: int = 4
    explore: int = 64  # gain sets sampled in the box (theta0 +- explore_span) to pick the starts; 0 = none
    explore_span: float = 3.0  # half-width of that box in log-gain units (3: a factor of 20 either way)
    spread: float = 0.5  # std of log-gain perturbation of the extra starts when explore = 0
    polish: int = 0  # evaluations of a local CMA-ES from the best gains after the steps (0 = none)
    polish_sigma: float = 0.3  # its initial step, log-gain units
    restart_sigma: float = 0.0  # lm: a stalled start that trails the best restarts near it, this std away; 0 = never
    seed: int = 0
    train_saturation: str = "hard"  # the saturation model the optimiser sees ("smooth": a differentiable one;
    # "surrogate": the hard values with the smooth derivative)
    grad_mode: str = "forward"  # optax methods; lm is always forward
    eval_every: int = 5
    checkpoint_every: int = 10
    float64: bool = False
    out: str = "runs/tune"

    def __post_init__(self):
        missing = [k for k in ARM_KEYS if getattr(self, k) is None]
        if missing:
            try:
                base = arms.defaults(self.arm, self.tip)
            except (ValueError, TypeError):  # validate() names the bad arm
                base = arms.defaults(arms.BOOK)
            for k in missing:
                setattr(self, k, list(base[k]))

    @property
    def n_joints(self) -> int:
        return arms.n_joints(self.arm, self.tip)

    def validate(self) -> "TuneConfig":
        """Check every field; raises ValueError naming the field and its accepted range."""
        def number(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ValueError(f"{name} must be a number (got {v!r})")
            return v

        def one_of(name, options):
            v = getattr(self, name)
            if not isinstance(v, str) or v not in options:
                raise ValueError(f"{name} must be one of {sorted(options)} (got {v!r})")

        def positive(name, allow_zero=False, upper=math.inf, allow_inf=False):
            v = number(name)
            lo_ok = v >= 0 if allow_zero else v > 0
            hi_ok = v <= upper and (allow_inf or math.isfinite(v))
            if not (lo_ok and hi_ok):
                lo = "[0" if allow_zero else "(0"
                hi = "inf]" if allow_inf else (f"{upper:g}]" if math.isfinite(upper) else "inf)")
                raise ValueError(f"{name} must be in {lo}, {hi} (got {v})")

        def integer(name, lo, hi):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}] (got {v!r})")

        def vector(name, lengths, check=None):
            v = getattr(self, name)
            if not isinstance(v, list) or len(v) not in lengths:
                raise ValueError(f"{name} must be a list of {' or '.join(map(str, lengths))} numbers (got {v!r})")
            for x in v:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x):
                    raise ValueError(f"{name} must hold numbers (got {v!r})")
                if check is not None and not check(x):
                    raise ValueError(f"{name} {check.__doc__} (got {v!r})")

        for name, options in (("law", LAWS), ("antiwindup", SCHEMES), ("trajectory", TRAJECTORIES),
                              ("cost", ERROR_TERMS), ("optimizer", OPTIMIZERS), ("schedule", SCHEDULES),
                              ("grad_mode", GRAD_MODES), ("train_saturation", SATURATION_MODELS),
                              ("velocity", VELOCITY_SOURCES), ("scenario_set", SCENARIO_SETS),
                              ("aggregate", AGGREGATES)):
            one_of(name, options)
        arms.check_name(self.arm)
        if not isinstance(self.tip, str):
            raise ValueError(f"tip must be a link name (got {self.tip!r})")
        n = self.n_joints
        book = self.arm == arms.BOOK
        for name in ("per_joint", "routh", "float64"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false (got {getattr(self, name)!r})")
        for name in ("horizon", "dt", "move_time", "tracking_time", "control_period", "period",
                     "m1", "m2", "a1", "a2", "mass_scale"):
            positive(name)
        if not book:
            book_value = {f.name: f.default for f in fields(self)}
            for name in ("m1", "m2", "a1", "a2", "g"):
                if getattr(self, name) != book_value[name]:
                    raise ValueError(f"{name} applies to arm 'two_link' only (the book's arm); arm {self.arm!r} "
                                     "takes its links from its model (scale them with mass_scale)")
        positive("rate_limit", allow_inf=True)
        positive("lr", upper=LR_MAX)  # a step on log-gains: e^10 is already a factor of 22,000
        positive("clip", upper=1e6)
        positive("spread", allow_zero=True, upper=SPREAD_MAX)
        positive("alpha", allow_zero=True, upper=1.0)
        for name in ("quantum", "noise", "rate_noise", "lag", "chatter_jump", "effort_weight", "torque_weight",
                     "margin_weight", "tv_weight"):
            positive(name, allow_zero=True)
        positive("cvar_alpha", allow_zero=True, upper=0.999)
        positive("max_chatter", allow_zero=True, upper=1.0)
        if number("min_gain_margin") != 0 and not 1 <= self.min_gain_margin <= 100:
            raise ValueError(f"min_gain_margin must be 0 (none) or in [1, 100] (got {self.min_gain_margin})")
        integer("min_delay_margin", 0, 10)
        if not math.isfinite(number("g")):
            raise ValueError(f"g must be a finite number (got {self.g!r})")
        last = self.m2 * self.mass_scale if book else float(arms.load(self.arm, self.tip).mass[-1]) * self.mass_scale
        if not -last < number("payload") < math.inf:
            raise ValueError(f"payload must be in (-m_last, inf) = ({-last:g}, inf) kg, m_last the last link's mass "
                             f"(got {self.payload!r})")
        if not 0 <= number("rate_pole") < 1:
            raise ValueError(f"rate_pole must be in [0, 1) (got {self.rate_pole!r})")
        if self.rate_noise > 0 and self.velocity == "difference":
            raise ValueError("rate_noise applies to a measured rate; velocity 'difference' has none")
        integer("delay", 0, MAX_DELAY)
        integer("noise_seed", 0, 2**32 - 1)
        integer("seed", 0, 2**32 - 1)
        integer("iterations", 1, MAX_ITERATIONS)
        integer("starts", 1, MAX_STARTS)
        integer("explore", 0, MAX_EXPLORE)
        positive("explore_span", upper=SPREAD_MAX * 2)
        integer("polish", 0, MAX_EXPLORE)
        positive("polish_sigma", upper=SPREAD_MAX)
        if not 0.0 <= self.restart_sigma <= SPREAD_MAX:
            raise ValueError(f"restart_sigma must be in [0, {SPREAD_MAX}] (got {self.restart_sigma})")
        if 0 < self.explore < self.starts:
            raise ValueError(f"explore must be 0 (no exploration) or at least starts = {self.starts} "
                             f"(got {self.explore})")
        if self.optimizer == "lm" and self.grad_mode == "reverse":
            raise ValueError("grad_mode 'reverse' applies to the optax optimisers; optimizer 'lm' builds its "
                             "Jacobian in forward mode (use grad_mode forward or auto)")
        if self.optimizer == "lm" and self.cost not in ("mse", "ise"):
            raise ValueError(f"optimizer 'lm' needs a sum-of-squares cost, 'mse' or 'ise' (got cost {self.cost!r}); "
                             "use optimizer adam for it")
        integer("eval_every", 1, MAX_ITERATIONS)
        integer("checkpoint_every", 1, MAX_ITERATIONS)
        ratio = self.control_period / self.dt
        if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1) or round(ratio) < 1:
            raise ValueError(f"dt must divide control_period a whole number of times (>= 1) "
                             f"(got dt={self.dt:g}, control_period={self.control_period:g}, ratio {ratio:.6g})")
        samples = self.horizon / self.control_period
        if abs(samples - round(samples)) > 1e-9 * max(samples, 1) or round(samples) < 1:
            raise ValueError(f"horizon must be a whole number (>= 1) of control periods "
                             f"(got horizon={self.horizon:g}, control_period={self.control_period:g})")
        if self.horizon / self.dt > MAX_STEPS:
            raise ValueError(f"dt must leave at most {MAX_STEPS:.0e} plant steps per rollout "
                             f"(got horizon/dt = {self.horizon / self.dt:.3g}); use dt >= {self.horizon / MAX_STEPS:g}")

        def pos(x):
            """must be in (0, inf]"""
            return x > 0

        def gain(x):
            """must be finite and >= 0"""
            return 0 <= x < math.inf

        def finite(x):
            """must be finite"""
            return math.isfinite(x)

        per_joint = (1, n) if n != 1 else (1,)
        vector("u_max", per_joint, pos)
        vector("fv", per_joint if book else (0,) + per_joint, gain)
        for name in ("amplitude", "phase", "offset", "disturbance", "target"):
            vector(name, per_joint, finite)
        vector("window", (2,))
        if not (0 <= self.window[0] < self.window[1]):
            raise ValueError(f"window must satisfy 0 <= start < end (got {self.window})")
        first_step = math.ceil(self.window[0] / self.dt - 1e-9)
        if self.window[0] >= self.horizon or first_step * self.dt >= self.window[1]:
            raise ValueError(f"window must hold at least one plant step of the horizon [0, {self.horizon:g}) s "
                             f"(got {self.window})")
        vector("x0", (0, 2 * n), finite)
        for name in ("kp", "kv", "ki"):
            vector(name, per_joint, gain)
        if not isinstance(self.also_tune, list) or len(set(self.also_tune)) != len(self.also_tune):
            raise ValueError(f"also_tune must be a list of distinct names from {list(ALSO_TUNE)} (got {self.also_tune!r})")
        for name in self.also_tune:
            if name not in ALSO_TUNE:
                raise ValueError(f"also_tune must hold names from {list(ALSO_TUNE)} (got {name!r})")
            key, value = ALSO_TUNE[name]
            if getattr(self, key) != value:
                raise ValueError(f"also_tune {name!r} needs {key} {value!r} (got {key} {getattr(self, key)!r})")
        if self.routh and not LAWS[self.law].integrating:
            raise ValueError(f"routh bounds ki, and law {self.law!r} has no integral term: drop routh or "
                             "choose an integrating law")
        if not self.float64:  # what float32 cannot hold would become inf only after the whole run
            for name in FLOAT32_CHECKED:
                v = getattr(self, name)
                for x in (v if isinstance(v, list) else [v]):
                    if math.isfinite(x) and abs(x) > FLOAT32_MAX:
                        raise ValueError(f"{name} = {x:g} overflows float32 (|x| <= {FLOAT32_MAX:.3g}); "
                                         "use float64 or a smaller value")
        if not isinstance(self.out, str) or not self.out:
            raise ValueError("out must be a folder path")
        if self.scenarios:
            validate_scenarios(self.scenarios, self)
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "TuneConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; known keys are {sorted(known)}")
        base = cls()
        vals = {}
        unbounded = {"inf": math.inf, "-inf": -math.inf}  # how result.json writes them (strict JSON)
        for k, v in d.items():
            default = getattr(base, k)
            if isinstance(default, float) and isinstance(v, str) and v in unbounded:
                v = unbounded[v]
            if isinstance(default, list) and isinstance(v, list):
                v = [unbounded.get(x, x) if isinstance(x, str) else x for x in v]
            if isinstance(default, list) and isinstance(v, (int, float)) and not isinstance(v, bool):
                v = [v]
            if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if isinstance(default, list) and isinstance(v, list):
                v = [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in v]
            vals[k] = v
        return cls(**vals)

    @classmethod
    def from_toml(cls, path: str) -> "TuneConfig":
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
        return cls.from_dict(d, source=f"config file {path!r}")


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


def to_toml(cfg: TuneConfig, **overrides) -> str:
    """The configuration as TOML, without ``out`` (so a repeat names its own folder), with ``overrides``."""
    d = {**cfg.to_dict(), **overrides}
    d.pop("out")
    return "".join(f"{k} = {_toml_value(v)}\n" for k, v in d.items())
