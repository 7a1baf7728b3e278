"""One process of the two-process test (tests/test_distributed.py): a batch of rollouts, saved by process 0.

Run as ``python -m jaxarm.distributed --processes 2 -- python tests/distributed_worker.py OUT.npz``
or alone (one process) with the same arguments.
"""

import sys

import jaxarm as ja
from jaxarm import distributed

multi = distributed.initialize()  # from the environment the launcher sets; alone: one process

import jax  # noqa: E402
import numpy as np  # noqa: E402

ja.enable_float64()
sim = ja.Simulation(controller=ja.get_law("classical_pid"), duration=0.2, u_max=35.0, dtype="float64")
B = 150  # not a multiple of the device count: the padding is exercised too
rng = np.random.default_rng(0)
g = ja.Gains(kp=np.exp(rng.uniform(5, 10, (B, 2))), kv=np.exp(rng.uniform(2, 6, (B, 2))),
             ki=np.exp(rng.uniform(3, 9, (B, 2))))
s = ja.evaluate_batch(sim, g, chunk_size=16)
assert s.ise.shape == (B, 2)
meta = np.array([multi, jax.process_count(), len(jax.devices()), len(jax.local_devices())])
if distributed.is_writer():
    np.savez(sys.argv[1], meta=meta, **{k: np.asarray(v) for k, v in s._asdict().items() if k != "extra"})
