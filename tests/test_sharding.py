"""A batch sharded over two (virtual CPU) devices equals the single-device result."""

import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import jaxarm as ja
    assert len(jax.devices()) == 2, jax.devices()
    sim = ja.book_simulation(ja.classical_pid, u_max=35.0, duration=0.3, dtype="float64")
    rng = np.random.default_rng(0)
    g = ja.Gains(rng.uniform(100, 3000, 37), rng.uniform(10, 120, 37), rng.uniform(0, 1000, 37))
    both = ja.evaluate_batch(sim, g, chunk_size=5)
    one = ja.evaluate_batch(sim, g, chunk_size=5, devices=jax.devices()[:1])
    plain = jax.vmap(lambda x: ja.evaluate(sim, x))(ja.batch_gains(g))
    for a, b, c in zip(both, one, plain):
        np.testing.assert_allclose(a, b, rtol=1e-12)
        np.testing.assert_allclose(a, c, rtol=1e-12)
    print("SHARDED-OK", both.ise.shape)
    """
)


def test_two_device_sweep_equals_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED-OK (37, 2)" in out.stdout
