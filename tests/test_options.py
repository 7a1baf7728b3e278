"""The option declarations: one per option, the command line and TOML made from them, former names read.

``tests/data/v0_run`` holds a ``config.toml`` and a ``checkpoint.npz`` written by the version before the
declarations (flat keys, the former names ``horizon``, ``noise``, ``rate_noise``, ``lag``, ``disturbance``,
``window``, also inside a scenario table), and the gains that run ended with.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import tomllib
import warnings

import pytest

from tuning import io
from tuning.config import TuneConfig, to_toml
from tuning.optimize import build_parser, config_from_args
from tuning.options import BY_NAME, OPTIONS, RENAMED, SCENARIO_KEYS, SECTIONS, DeprecatedOption, describe

V0 = os.path.join(os.path.dirname(__file__), "data", "v0_run")


def test_one_declaration_per_field_flag_and_table():
    assert [f.name for f in dataclasses.fields(TuneConfig)] == [o.name for o in OPTIONS]
    assert {o.section for o in OPTIONS} == set(SECTIONS)
    flags = {}
    for a in build_parser()._actions:
        flags.setdefault(a.dest, []).extend(a.option_strings)
    defaults = TuneConfig().to_dict()
    for o in OPTIONS:
        if o.kind != "tables":
            assert o.flag in flags[o.name], o.name
        assert defaults[o.name] is not None, o.name  # the arm's defaults are filled in
    text = to_toml(TuneConfig())
    tables = tomllib.loads(text)
    assert set(tables) == set(SECTIONS)
    for section, keys in tables.items():
        assert all(BY_NAME[k].section == section for k in keys)


def test_help_names_every_flag_and_its_default():
    text = build_parser().format_help()
    for o in OPTIONS:
        if o.kind != "tables":
            assert o.flag in text, o.flag
    assert "(default 10)" in text and "(default off)" in text  # duration; rate_limit's word
    for old in RENAMED:
        assert f"--{old.replace('_', '-')} " not in text  # former flags work but are not shown


def test_words_round_trip_and_are_the_one_spelling_of_off():
    cfg, _ = config_from_args(["--rate-limit", "off", "--min-gain-margin", "off", "--u-max", "off",
                               "--explore", "off", "--tv-weight", "off", "--x0", "trajectory"])
    assert cfg.rate_limit == math.inf and cfg.min_gain_margin == 0.0 and cfg.u_max == [math.inf]
    assert cfg.explore == 0 and cfg.tv_weight == 0.0 and cfg.x0 == []
    text = to_toml(cfg)
    assert 'rate_limit = "off"' in text and 'min_gain_margin = "off"' in text and 'x0 = "trajectory"' in text
    back = TuneConfig.from_dict({**tomllib.loads(text), "out": cfg.out})
    assert back == cfg
    # the numbers the words stand for are still read
    assert TuneConfig.from_dict({"rate_limit": "inf", "min_gain_margin": 0}).validate().rate_limit == math.inf


def test_every_declared_range_is_checked_under_the_options_name():
    tried = 0
    for o in OPTIONS:
        if o.kind not in ("float", "int") or o.check is None:
            continue
        bad = o.check.hi + 1 if math.isfinite(o.check.hi) else o.check.lo - 1
        if o.kind == "int":
            bad = int(bad)
        if any(bad == w for w in o.words.values()):
            continue
        with pytest.raises(ValueError, match=rf"^{o.name} must be .*{re.escape(str(o.check))}"):
            TuneConfig(**{o.name: bad}).validate()
        tried += 1
    assert tried >= 35
    with pytest.raises(ValueError, match="law must be one of"):
        TuneConfig(law="pdd").validate()
    with pytest.raises(ValueError, match=r"rate_limit must be 'off' or in \(0, inf\]"):
        TuneConfig(rate_limit=-1.0).validate()
    assert "'off' or in [1, 100]" == describe(BY_NAME["min_gain_margin"])


def test_former_flags_keys_and_fields_still_work_with_a_warning():
    with pytest.warns(DeprecatedOption, match="--horizon is now --duration"):
        cfg, _ = config_from_args(["--horizon", "0.5", "--noise", "1e-5", "--lag", "0.002"])
    assert (cfg.duration, cfg.noise_std, cfg.time_constant) == (0.5, 1e-5, 0.002)
    with pytest.warns(DeprecatedOption, match="'window' is now 'cost_window'"):
        assert TuneConfig.from_dict({"window": [0.1, 1.0]}).cost_window == [0.1, 1.0]
    with pytest.warns(DeprecatedOption, match="'disturbance' is now 'tau_d'"):
        assert TuneConfig(disturbance=[1.0]).tau_d == [1.0]
    with pytest.warns(DeprecatedOption, match="TuneConfig.horizon is now TuneConfig.duration"):
        assert TuneConfig().horizon == 10.0
    with pytest.warns(DeprecatedOption, match="'rate_noise' is now 'rate_noise_std'"):
        cfg = TuneConfig(scenarios=[{"name": "a", "rate_noise": 1e-3}])
    assert cfg.scenarios == [{"name": "a", "rate_noise_std": 1e-3}] and "rate_noise_std" in SCENARIO_KEYS
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecatedOption)
        config_from_args(["--duration", "0.5", "--noise-std", "1e-5"])  # the current names warn of nothing


def test_sections_in_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[loop]\nduration = 0.5\n[sensor]\nnoise_std = "off"\ndelay = 2\n'
                    '[[scenarios]]\nname = "n"\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecatedOption)
        cfg = TuneConfig.from_toml(str(path)).validate()
    assert (cfg.duration, cfg.noise_std, cfg.delay, cfg.scenarios) == (0.5, 0.0, 2, [{"name": "n"}])
    path.write_text("[loop]\ndelay = 2\n")
    with pytest.raises(ValueError, match=r"'delay' belongs in \[sensor\], not \[loop\]"):
        TuneConfig.from_toml(str(path))
    path.write_text("[sensor]\nnoise_level = 2\n")
    with pytest.raises(ValueError, match=r"unknown key 'noise_level' in \[sensor\]; its keys are"):
        TuneConfig.from_toml(str(path))
    path.write_text("duration = 0.5\n")
    with pytest.warns(DeprecatedOption, match="keys outside a section"):
        assert TuneConfig.from_toml(str(path)).duration == 0.5


def _v0_config():
    with pytest.warns(DeprecatedOption):
        return TuneConfig.from_toml(os.path.join(V0, "config.toml"))


def test_config_and_checkpoint_of_the_former_version_are_read():
    # the former version had no noise bound nor deployability goals; their "auto" is a default of later ones
    cfg = dataclasses.replace(_v0_config(), max_noise_step=0.0, max_overshoot=math.inf, min_disk_margin=0.0).validate()
    assert (cfg.duration, cfg.noise_std, cfg.time_constant, cfg.tau_d, cfg.cost_window) == (
        0.2, 1e-5, 0.002, [0.5, 0.0], [0.05, 0.2])
    assert cfg.scenarios[1] == {"name": "noisy", "noise_std": 2e-5, "rate_noise_std": 1e-3, "noise_seed": 3}
    meta, _ = io.read_checkpoint(os.path.join(V0, "checkpoint.npz"))
    from tuning.tuner import _checkpoint_key, _resume_key

    # the renamed fields map to the old key; polish_share 'auto' is 0 at its 6 parameters, what that run did
    assert meta["config_hash"] == _checkpoint_key(cfg, 6)
    assert meta["config_hash"] != _checkpoint_key(cfg, 12)  # where 'auto' hands half the steps to the polish
    assert meta["config_hash"] != _checkpoint_key(dataclasses.replace(cfg, duration=0.3), 6)
    # an option added since is out of the key at its default, in it otherwise
    other = dataclasses.replace(cfg, law="ros2_pid", i_clamp=5.0)
    assert "i_clamp" in _resume_key(other) and "i_clamp" not in _resume_key(cfg)
    # ... or at the value its absence meant, where its default has changed since
    assert "max_noise_step" not in _resume_key(cfg) and "max_noise_step" in _resume_key(_v0_config())


def test_auto_is_a_word_no_number_stands_for():
    """max_noise_step 'auto' is held as the word: -1 (the number it was held as) is refused, by the command
    line and a config, naming the option and its range; 'auto' round-trips through TOML; the resume key
    still holds it as before, so runs started under it resume."""
    from tuning.tuner import _resume_key

    cfg = TuneConfig()
    assert cfg.max_noise_step == "auto" and TuneConfig(max_noise_step="auto").validate() is not None
    assert TuneConfig.from_dict(tomllib.loads(to_toml(cfg))).max_noise_step == "auto"
    assert _resume_key(cfg)["max_noise_step"] == -1.0
    with pytest.raises(ValueError, match=r"max_noise_step must be 'off' or 'auto' or in \[0, 10\] \(got -1.0\)"):
        TuneConfig(max_noise_step=-1.0).validate()
    with pytest.raises(ValueError, match=r"max_noise_step must be 'off' or 'auto' or in \[0, 10\]"):
        TuneConfig.from_dict({"robustness": {"max_noise_step": -1}}).validate()


def test_a_run_started_under_a_former_default_is_told_how_to_resume(tmp_path):
    from tuning.tuner import tune

    cfg = dataclasses.replace(_v0_config(), out=str(tmp_path / "run"))
    os.makedirs(cfg.out)
    shutil.copy(os.path.join(V0, "checkpoint.npz"), cfg.out)
    with pytest.raises(ValueError, match=r"former default \(max_noise_step 'off', max_overshoot 'off', min_disk_margin "
                                         r"'off'\); add --max-noise-step off --max-overshoot off --min-disk-margin off "
                                         r"to resume it, or use --fresh"):
        tune(cfg, log=lambda s: None)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["checkpoint.npz"]  # nothing written


@pytest.mark.slow
def test_the_former_versions_run_resumes_with_its_gains(tmp_path):
    from tuning.tuner import tune

    cfg = dataclasses.replace(_v0_config(), out=str(tmp_path / "run"), max_noise_step=0.0, max_overshoot=math.inf,
                              min_disk_margin=0.0)
    os.makedirs(cfg.out)
    shutil.copy(os.path.join(V0, "checkpoint.npz"), cfg.out)
    seen = []
    result = tune(cfg, log=lambda s: None, notice=seen.append)
    assert any("resuming from iteration 2" in s for s in seen)
    expected = json.load(open(os.path.join(V0, "expected.json")))
    assert result["tuned"]["gains"] == expected["tuned_gains"]
    assert result["tuned"]["cost"] == pytest.approx(expected["tuned_cost"], rel=1e-6)

