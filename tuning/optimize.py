"""python -m tuning.optimize: tune kp, kv, ki with gradients through the rollout.

With no arguments: PID independent joint control of the book's two-link arm on
the book's trajectory (10 s, x0 = (0.1, 0, 0, 0)) under +-35 N m torque limits,
starting from the book's kp = 2500, kv = 100, ki = 1000, tuned per joint on a
set of scenarios with margin constraints.  --arm puma560, --arm panda or
--arm FILE.urdf tunes another arm about its home pose.
"""

from __future__ import annotations

# Only the standard library at import: JAX starts inside main(), where a Ctrl-C
# during start-up is held back and answered with exit code 130.
import argparse
import math
import os
import signal
import sys

PROG = "python -m tuning.optimize"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no usage dump
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _vector(text):
    try:
        return [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    from jaxarm.antiwindup import SCHEMES
    from jaxarm.laws import LAWS
    from tuning.config import GRAD_MODES, OPTIMIZERS, SATURATION_MODELS, SCHEDULES, TRAJECTORIES, TuneConfig
    from tuning.costs import ERROR_TERMS

    d = TuneConfig()
    p = _Parser(
        prog=PROG,
        description=__doc__.split("\n\n", 1)[1].strip(),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        argument_default=argparse.SUPPRESS,
    )
    a = p.add_argument
    a("--config", metavar="FILE", help="TOML file with any of the keys below (flags given here override it)")
    a("--fresh", action="store_true", help="discard a checkpoint in --out instead of resuming from it")
    a("--quiet", action="store_true", help="no progress lines")
    a("--distributed", action="store_true",
      help="join the processes of a cluster job JAX detects (srun, mpirun): the starts and judged batches are split "
           "over all of them, process 0 writes (python -m jaxarm.distributed starts local ones without this flag)")
    g = p.add_argument_group("problem")
    g.add_argument("--law", choices=sorted(LAWS), help=f"control law (default {d.law})")
    g.add_argument("--antiwindup", choices=sorted(SCHEMES), help=f"anti-windup scheme (default {d.antiwindup})")
    g.add_argument("--tracking-time", dest="tracking_time", type=float, help=f"back-calculation T_t in s (default {d.tracking_time})")
    g.add_argument("--alpha", type=float, help=f"observer-polynomial pole in [0, 1] (default {d.alpha})")
    g.add_argument("--also-tune", dest="also_tune", nargs="+", choices=("tracking_time", "alpha", "N"),
                   help="law parameters tuned with the gains: tracking_time (back_calculation, log scale), alpha "
                        "(observer_polynomial, in (0, 1)), N (digital_pid's derivative filter, in (1, 100)) "
                        "(default none)")
    g.add_argument("--trajectory", choices=TRAJECTORIES,
                   help=f"desired motion; book is another name for sinusoid, whose defaults are the book's (default {d.trajectory})")
    g.add_argument("--amplitude", type=_vector, help=f"sinusoid amplitude per joint, rad (default {d.amplitude})")
    g.add_argument("--period", type=float, help=f"sinusoid period, s (default {d.period})")
    g.add_argument("--phase", type=_vector, help="sinusoid phase per joint, rad (default 0,pi/2,0,pi/2,...)")
    g.add_argument("--offset", type=_vector, help="sinusoid centre and start of setpoint/quintic moves, rad "
                   f"(default {d.offset} for two_link, the arm's home pose for others)")
    g.add_argument("--target", type=_vector,
                   help=f"end point of setpoint/quintic, rad (default {d.target}; others: home + 0.2)")
    g.add_argument("--move-time", dest="move_time", type=float, help=f"quintic move duration, s (default {d.move_time})")
    g.add_argument("--x0", type=_vector, help="initial q (n numbers) then qdot (n); empty string = start on the "
                   f"trajectory (default {d.x0} for two_link, empty for other arms)")
    g.add_argument("--horizon", type=float, help=f"simulated time, s (default {d.horizon})")
    g.add_argument("--control-period", dest="control_period", type=float,
                   help=f"T: the law runs every T s (default {d.control_period:g}: the book's 1 kHz loop)")
    g.add_argument("--dt", type=float, help=f"RK4 step of the plant, s, a whole divisor of T (default {d.dt:g})")
    g.add_argument("--u-max", dest="u_max", type=_vector,
                   help=f"torque limit per joint, N m; inf = none (default {d.u_max} for two_link; a model's published "
                        "limits (panda, a URDF's <limit effort>), else inf)")
    g.add_argument("--disturbance", type=_vector, help=f"constant disturbance torque tau_d, N m (default {d.disturbance})")
    g = p.add_argument_group("plant")
    g.add_argument("--arm", help="two_link (the book's arm, Example 3.2-2), puma560, panda, or the path of a URDF "
                   f"file of a serial chain; vectors are one value or one per joint (default {d.arm})")
    g.add_argument("--tip", help="URDF arm: the link that ends the chain, whose frame holds the payload "
                   "(default: where the chain ends; needed when fixed branches end it)")
    for name, unit in (("m1", "kg"), ("m2", "kg"), ("a1", "m"), ("a2", "m"), ("g", "m/s^2")):
        g.add_argument(f"--{name}", type=float, help=f"two_link: {name}, {unit} (default {getattr(d, name):g})")
    g.add_argument("--mass-scale", dest="mass_scale", type=float, help="factor on every link's mass and inertia (default 1)")
    g.add_argument("--payload", type=float, help="mass added at the end of the last link, kg, > minus that link's mass "
                   "(default 0)")
    g.add_argument("--fv", type=_vector, help=f"viscous friction per joint, N m s/rad (default {d.fv} for two_link, "
                   "the model's own for others)")
    g = p.add_argument_group("sensors (what the law measures)")
    g.add_argument("--quantum", type=float, help="encoder resolution, rad; 0 = exact (default 0)")
    g.add_argument("--noise", type=float, help="std of position measurement noise, rad (default 0)")
    g.add_argument("--rate-noise", dest="rate_noise", type=float, help="std of measured-rate noise, rad/s (default 0)")
    g.add_argument("--delay", type=int, help="measurement delay, whole control periods (default 0)")
    g.add_argument("--velocity", choices=("measured", "difference"),
                   help="rate the law sees: measured, or filtered differences of positions (default measured)")
    g.add_argument("--rate-pole", dest="rate_pole", type=float, help="pole of the difference filter, [0, 1) (default 0)")
    g.add_argument("--noise-seed", dest="noise_seed", type=int, help="seed of the noise's jax.random key (default 0)")
    g = p.add_argument_group("actuator (after the clip at --u-max)")
    g.add_argument("--rate-limit", dest="rate_limit", type=float, help="torque-rate limit, N m/s; inf = none (default inf)")
    g.add_argument("--lag", type=float, help="first-order actuator lag time constant, s; 0 = none (default 0)")
    g.add_argument("--chatter-jump", dest="chatter_jump", type=float,
                   help="applied-torque jump per step counted as chatter, N m; 0 = half the limit (default 0)")
    g = p.add_argument_group("robust, constrained tuning (scenario tables: TOML [[scenarios]])")
    g.add_argument("--scenario-set", dest="scenario_set", choices=("default", "nominal"),
                   help="default: nominal, payload -20 %%, 16-bit encoder with noise, 1-sample delay; "
                        f"nominal: the configured loop only (default {d.scenario_set})")
    g.add_argument("--aggregate", choices=("mean", "worst", "cvar"), help=f"over the scenarios (default {d.aggregate})")
    g.add_argument("--cvar-alpha", dest="cvar_alpha", type=float, help=f"CVaR level in [0, 1) (default {d.cvar_alpha})")
    g.add_argument("--min-gain-margin", dest="min_gain_margin", type=float,
                   help=f"sampled-loop gain margin every scenario's loop must keep; 0 = none (default {d.min_gain_margin:g})")
    g.add_argument("--min-delay-margin", dest="min_delay_margin", type=int,
                   help=f"extra samples of delay it must tolerate (default {d.min_delay_margin})")
    g.add_argument("--margin-weight", dest="margin_weight", type=float,
                   help=f"weight of the margin penalty in training (default {d.margin_weight:g})")
    g.add_argument("--tv-weight", dest="tv_weight", type=float,
                   help=f"weight of the applied torque's variation, per N m/s (default {d.tv_weight:g})")
    g.add_argument("--max-chatter", dest="max_chatter", type=float,
                   help=f"share of chattering samples a result may have in any scenario (default {d.max_chatter:g})")
    g = p.add_argument_group("cost")
    g.add_argument("--cost", choices=ERROR_TERMS, help=f"error term (default {d.cost})")
    g.add_argument("--window", type=_vector, help="t_start,t_end of the error term, s (default 0,inf)")
    g.add_argument("--effort-weight", dest="effort_weight", type=float, help="weight of mean u^2 (default 0)")
    g.add_argument("--torque-weight", dest="torque_weight", type=float,
                   help="weight of mean (|u_cmd| - u_max)_+^2, commanding past the limit (default 0)")
    g = p.add_argument_group("gains")
    g.add_argument("--kp", type=_vector, help=f"initial kp, one value or one per joint (default {d.kp[0]:g})")
    g.add_argument("--kv", type=_vector, help=f"initial kv (default {d.kv[0]:g})")
    g.add_argument("--ki", type=_vector, help=f"initial ki, ignored by PD laws (default {d.ki[0]:g})")
    g.add_argument("--per-joint", dest="per_joint", action=argparse.BooleanOptionalAction,
                   help=f"each joint its own kp, kv, ki; --no-per-joint: one set for all (default {d.per_joint})")
    g.add_argument("--routh", action="store_true", help="keep ki below the Routh bound (3.4-62) of each joint")
    g = p.add_argument_group("optimiser")
    g.add_argument("--optimizer", choices=OPTIMIZERS,
                   help=f"lm: Levenberg-Marquardt on the tracking residuals; or an optax method (default {d.optimizer})")
    g.add_argument("--lr", type=float, help=f"optax methods: learning rate on log-gains (default {d.lr})")
    g.add_argument("--iterations", type=int, help=f"optimiser steps (default {d.iterations})")
    g.add_argument("--clip", type=float,
                   help=f"optax methods: gradient global-norm clip; lm: longest step, log-gain units (default {d.clip})")
    g.add_argument("--schedule", choices=SCHEDULES, help=f"optax methods: learning-rate schedule (default {d.schedule})")
    g.add_argument("--starts", type=int, help=f"initial gain sets tuned at once (default {d.starts})")
    g.add_argument("--explore", type=int,
                   help=f"gain sets sampled (Latin hypercube) around the initial gains to choose the starts; "
                        f"0 = start from the initial gains and --spread perturbations (default {d.explore})")
    g.add_argument("--explore-span", dest="explore_span", type=float,
                   help=f"half-width of the sampled box, log-gain units (default {d.explore_span:g}: a factor of 20)")
    g.add_argument("--spread", type=float,
                   help=f"with --explore 0: std of the log-gain perturbation of starts 2.. (default {d.spread})")
    g.add_argument("--polish", type=int,
                   help=f"evaluations of a local CMA-ES from the best gains after the steps, which then stop "
                        f"early and leave it their budget once they stall; 0 = none (default {d.polish})")
    g.add_argument("--polish-sigma", dest="polish_sigma", type=float,
                   help=f"its initial step, log-gain units (default {d.polish_sigma:g})")
    g.add_argument("--restart-sigma", dest="restart_sigma", type=float,
                   help=f"lm: a start that has stalled more than 1 %% above the best one restarts at the best "
                        f"point plus a normal perturbation of this std in log-gain units; 0 = never "
                        f"(default {d.restart_sigma:g})")
    g.add_argument("--seed", type=int, help=f"random seed of the starts, restarts and polishing (default {d.seed})")
    g.add_argument("--train-saturation", dest="train_saturation", choices=SATURATION_MODELS,
                   help=f"saturation model the gradients see; results always use hard clipping (default {d.train_saturation})")
    g.add_argument("--grad-mode", dest="grad_mode", choices=GRAD_MODES,
                   help=f"optax methods: gradient mode; lm is always forward (default {d.grad_mode})")
    g.add_argument("--eval-every", dest="eval_every", type=int, help=f"iterations between hard-model evaluations (default {d.eval_every})")
    g.add_argument("--checkpoint-every", dest="checkpoint_every", type=int, help=f"iterations between checkpoints (default {d.checkpoint_every})")
    g.add_argument("--float64", action="store_true", help="simulate in float64")
    g.add_argument("--out", help=f"output folder (default {d.out})")
    return p


def config_from_args(argv):
    """(TuneConfig, flags) from the command line and an optional --config file."""
    from tuning.config import TuneConfig

    args = build_parser().parse_args(argv)
    given = vars(args).copy()
    flags = {k: given.pop(k, False) for k in ("fresh", "quiet", "distributed")}
    path = given.pop("config", None)
    base = TuneConfig.from_toml(path).to_dict() if path else {}
    cfg = TuneConfig.from_dict({**base, **given}, source="arguments").validate()
    return cfg, argparse.Namespace(**flags)


def _fmt_list(v, fmt):
    return "[" + ", ".join(fmt(x) for x in v) + "]"


def _margin(m, key, fmt):
    if m is None or "not_available" in m:
        return "n/a"
    return "inf" if m[key] is None else fmt(m[key])


def format_report(r: dict) -> str:
    def gains(g):
        return "  ".join(f"{k}={v:.5g}" if not isinstance(v, list) else f"{k}={[round(x, 4) for x in v]}"
                         for k, v in g.items())

    c = r["config"]
    pct = lambda x: f"{100 * x:.1f}%"
    lines = [
        f"arm {c.get('arm', 'two_link')}, law {c['law']}, anti-windup {c['antiwindup']}, cost {c['cost']}, limits {c['u_max']} N m, "
        f"horizon {c['horizon']:g} s, control period T = {1e3 * c['control_period']:g} ms, plant step dt = "
        f"{1e3 * c['dt']:g} ms, gradient mode {r['grad_mode']}",
    ]
    f = r["feasibility"]
    lines.append(f"trajectory needs peak torque {_fmt_list(f['required'], lambda x: f'{x:.1f}')} N m of "
                 f"{f['u_max']} N m" + ("" if f["feasible"] else ": INFEASIBLE, no gains can track it exactly"))
    lines.append(f"{'':8s}{'set cost':>11s}{'worst |e|':>11s}{'TV (N m/s)':>18s}{'chatter':>16s}{'at limit':>16s}"
                 f"{'gain margin':>13s}{'delay margin':>14s}")
    for key in ("initial", "tuned"):
        x = r[key]
        m = x["margins"]
        row = (f"{key:8s}{x['cost']:11.4e}{x['worst_error']:11.4e}"
               f" {_fmt_list(x['torque_variation'], lambda v: f'{v:.0f}'):>17s}"
               f" {_fmt_list(x['chatter'], pct):>15s} {_fmt_list(x['saturated_fraction'], pct):>15s}"
               f"{_margin(m, 'gain_margin', lambda v: f'{v:.2f}'):>13s}"
               f"{_margin(m, 'delay_margin', lambda v: 'unstable' if v < 0 else f'{int(v)} samples'):>14s}")
        if x["diverged"]:
            row += f"  DIVERGED at t = {x['diverged_at']:.3f} s"
        lines.append(row)
    for key in ("initial", "tuned"):
        x = r[key]
        parts = []
        for name, label in (("fine_dt", "dt/4 at the same T"), ("period_x2", "T x 2"), ("no_limit", "no torque limit")):
            ch = x["checks"][name]
            if "skipped" in ch:
                parts.append(f"{label}: skipped ({ch['skipped']})")
                continue
            text = f"{label}: cost {ch['cost']:.3e}, TV {_fmt_list(ch['torque_variation'], lambda v: f'{v:.0f}')}"
            if ch["diverged"]:
                text += f", DIVERGED at t = {ch['diverged_at']:.3f} s"
            parts.append(text)
        lines.append(f"{key} checks: " + "; ".join(parts))
    names = [x["name"] for x in r["initial"].get("scenarios", [])]
    if len(names) > 1:
        lines.append(f"scenarios ({r['aggregate']} over {len(names)}; margins at the configured delay are the "
                     "constraint, in the delay scenario they include its delay):")
        for i, name in enumerate(names):
            a, b = r["initial"]["scenarios"][i], r["tuned"]["scenarios"][i]
            gm = lambda x: "n/a" if x["gain_margin"] is None else f"{x['gain_margin']:.2f}"  # noqa: E731
            div = lambda x: " DIVERGED" if x["diverged"] else ""  # noqa: E731
            lines.append(f"  {name:24s} cost {a['cost']:.3e} -> {b['cost']:.3e}{div(b)}   TV "
                         f"{sum(a['torque_variation']):.0f} -> {sum(b['torque_variation']):.0f} N m/s   chatter "
                         f"{100 * max(a['chatter']):.1f}% -> {100 * max(b['chatter']):.1f}%   gain margin {gm(a)} -> {gm(b)}")
    c = r.get("constraints")
    if c:
        lines.append(f"constraints (gain margin >= {c['min_gain_margin']:g}, delay margin >= {c['min_delay_margin']} "
                     f"samples, chatter <= {100 * c['max_chatter']:g}% in every scenario): "
                     + ("met by the tuned gains" if c["met"] else "NOT MET by the tuned gains: no start satisfied them")
                     + ("" if c["margins_enforced"] else " (this law has no sampled-loop model: margins not enforced)"))
        lines.append(f"nominal cost: initial {r['initial']['nominal_cost']:.4e}, tuned {r['tuned']['nominal_cost']:.4e}")
    lines.append(f"peak torque commanded / applied: initial {_fmt_list(r['initial']['peak_command'], lambda v: f'{v:.1f}')}"
                 f" / {_fmt_list(r['initial']['peak_applied'], lambda v: f'{v:.1f}')}, tuned "
                 f"{_fmt_list(r['tuned']['peak_command'], lambda v: f'{v:.1f}')} / "
                 f"{_fmt_list(r['tuned']['peak_applied'], lambda v: f'{v:.1f}')} N m")
    extra = lambda x: ("  " + gains(x["law_params"])) if x.get("law_params") else ""  # noqa: E731
    lines.append(f"initial gains: {gains(r['initial']['gains'])}{extra(r['initial'])}")
    where = ("found by the polish" if r["tuned"]["iteration"] == "polish"
             else f"start {r['tuned']['start']}, iteration {r['tuned']['iteration']}")
    lines.append(f"tuned gains:   {gains(r['tuned']['gains'])}{extra(r['tuned'])}  ({where})")
    ratio = r["initial"]["cost"] / r["tuned"]["cost"] if r["tuned"]["cost"] > 0 else math.inf
    t = r["time_s"]
    polished = f", polish {t['polish']:.1f} s" if r["history"].get("polish") else ""
    lines.append(f"cost reduced {ratio:.2f}x; time {t['total']:.1f} s (optimisation {t['optimisation']:.1f} s"
                 f"{polished})")
    progs = r.get("compilations")
    if progs:
        lines.append(f"programs: {progs['compiled']} compiled, {progs['loaded_from_cache']} loaded from the "
                     "compilation cache")
    return "\n".join(lines)


def _error(message) -> int:
    sys.stderr.write(f"{PROG}: error: {message}\n")
    return 2


def _hold_sigint(seen: list):
    """Note a Ctrl-C instead of raising it (while JAX starts); returns the function that restores it."""
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: seen.append(True))
    except ValueError:  # not the main thread: nothing to hold
        return lambda: None
    return lambda: signal.signal(signal.SIGINT, previous)


def main(argv=None) -> int:
    seen: list = []
    restore = _hold_sigint(seen)
    try:
        try:
            cfg, flags = config_from_args(argv)
        except SystemExit as exc:  # --help, or an argparse error already printed
            return int(exc.code or 0)
        except ValueError as exc:
            return _error(exc)
        import jax

        from jaxarm.parallel import use_host_cores

        use_host_cores()  # one CPU device per core: the starts run in parallel
        from jaxarm import cache, distributed

        cache.enable()  # a second run of the same problem loads its programs instead of compiling them

        try:  # several processes (JAX_COORDINATOR_ADDRESS ... or --distributed): join them first
            distributed.initialize(cluster=flags.distributed)
        except (ValueError, RuntimeError) as exc:
            return _error(exc)
        jax.devices()  # start the backend now, with Ctrl-C held
    finally:
        restore()
    if seen:
        sys.stderr.write("interrupted before the run started; nothing was written\n")
        return 130
    try:
        return _run(cfg, flags)
    except ValueError as exc:
        return _error(exc)
    except KeyboardInterrupt:
        from tuning.tuner import CHECKPOINT

        if os.path.exists(os.path.join(cfg.out, CHECKPOINT)):
            sys.stderr.write(f"interrupted: rerun the same command to resume from the checkpoint in {cfg.out}\n")
        else:
            sys.stderr.write("interrupted before the first checkpoint; nothing to resume\n")
        return 130


def _run(cfg, flags) -> int:
    from tuning import io, plots
    from tuning.config import to_toml
    from tuning.tuner import OUTPUTS, tune

    from jaxarm.distributed import is_writer

    log = (lambda s: None) if flags.quiet else (lambda s: print(s, flush=True))
    notice = lambda s: sys.stderr.write(s + "\n") if flags.quiet else print(s, flush=True)  # noqa: E731
    if not is_writer():  # another process of a multi-process run: it computes, process 0 writes
        tune(cfg, fresh=flags.fresh, log=lambda s: None, notice=lambda s: None)
        return 0
    io.prepare_folder(cfg.out)
    with io.FolderLock(cfg.out):  # held through the final writes, not only the optimisation
        result = tune(cfg, fresh=flags.fresh, log=log, notice=notice)
        traces = result.pop("_traces")
        result["files"] = dict(OUTPUTS)
        path = lambda key: os.path.join(cfg.out, OUTPUTS[key])  # noqa: E731
        plots.cost_history(result, path("cost_plot"))
        plots.tracking(result, traces, path("tracking_plot"))
        plots.scenarios(result, path("scenario_plot"))
        # the mode that ran, and no folder: `--config config.toml --out elsewhere` repeats the run elsewhere
        io.write_text(path("config"), to_toml(cfg, grad_mode=result["grad_mode"]))
        io.write_json(path("result"), result)
    print(format_report(result))
    print(f"wrote {', '.join(path(k) for k in OUTPUTS)}")
    return 0


if __name__ == "__main__":
    code = main()
    from tuning.report import STUCK

    if STUCK:  # a report that never returned holds a thread XLA may wait on at exit: leave without it
        sys.stderr.write(f"{PROG}: gave up waiting for {', '.join(STUCK)}; the results were written without it\n")
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
