"""The persistent compilation cache: where it lives, how it is turned off, and a second CLI run that
loads its programs instead of compiling them."""

import json
import os
import subprocess
import sys

import jax
import pytest

from jaxarm import cache

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def restore_cache_config():
    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs,
              jax.config.jax_persistent_cache_min_entry_size_bytes)
    yield
    jax.config.update("jax_compilation_cache_dir", before[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", before[2])


def test_where_the_cache_lives(monkeypatch, tmp_path, restore_cache_config):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.default_dir() == tmp_path / "xdg" / "jaxarm" / "xla"
    for off in ("0", "off", "OFF", "no"):
        monkeypatch.setenv(cache.ENV, off)
        assert cache.enable() is None
    assert cache.enable("off") is None
    monkeypatch.setenv(cache.ENV, str(tmp_path / "mine"))
    assert cache.enable() == str(tmp_path / "mine") and (tmp_path / "mine").is_dir()
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mine")
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
    assert cache.enable(str(tmp_path / "explicit")) == str(tmp_path / "explicit")  # an argument wins
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.warns(UserWarning, match="compilation cache off"):
        assert cache.enable(str(blocked / "sub")) is None


def test_counter_counts_compilations_and_nests():
    f = jax.jit(lambda x: x * 3.0 + 1.0)
    x = jax.numpy.ones(7)
    with cache.CompileCounter() as outer:
        with cache.CompileCounter() as inner:
            f(x).block_until_ready()
        f(x).block_until_ready()  # in memory: no compilation
    assert inner.compiled == 1 and outer.compiled == 1


def _cli(tmp_path, name):
    out = tmp_path / name
    env = dict(os.environ, JAXARM_CACHE=str(tmp_path / "xla"))
    args = ["--duration", "0.5", "--iterations", "2", "--explore", "8", "--starts", "2", "--quiet",
            "--out", str(out)]
    done = subprocess.run([sys.executable, "-m", "tuning.optimize", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "result.json").read_text())


def test_a_second_cli_run_loads_its_programs(tmp_path):
    """The same problem run twice from the command line, sharing a cache folder: the second run
    compiles at most 2 programs and gives the same result."""
    first = _cli(tmp_path, "a")
    second = _cli(tmp_path, "b")
    assert first["compilations"]["compiled"] > 10
    assert second["compilations"]["compiled"] <= 2, second["compilations"]
    assert second["compilations"]["loaded_from_cache"] >= first["compilations"]["compiled"] - 2
    assert second["tuned"]["gains"] == first["tuned"]["gains"] and second["tuned"]["cost"] == first["tuned"]["cost"]


def test_a_crowded_process_drops_its_compiled_programs():
    held = cache.memory_maps()
    if held is not None:  # Linux: both counts read from /proc
        assert 0 < held[0] < held[1]
    f = jax.jit(lambda x: x * 5.0 - 2.0)
    f(jax.numpy.ones(3)).block_until_ready()
    assert f._cache_size() == 1
    assert not cache.release_if_crowded(0.5, maps=(100, 1000))  # under half the limit: kept
    assert f._cache_size() == 1
    assert cache.release_if_crowded(0.5, maps=(600, 1000))
    assert f._cache_size() == 0
    assert float(f(jax.numpy.ones(3))[0]) == 3.0  # compiled again on the next call
    with pytest.raises(ValueError, match="share must be in"):
        cache.release_if_crowded(1.5)
