"""Regenerate every figure and table of experiments/README.md: python -m experiments.run_all"""

from __future__ import annotations

import sys
import time

from experiments import (
    digital_control, example_3_4_4, gain_grids, noise_to_torque, real_loop, steady_state, theorem_3_4_2,
    tuning_baselines,
)

ALL = [example_3_4_4, steady_state, theorem_3_4_2, digital_control, gain_grids, real_loop, tuning_baselines,
       noise_to_torque]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__ + "\nOptions: --quick (small versions of every experiment).")
        return 0
    unknown = [a for a in argv if a != "--quick"]
    if unknown:
        sys.stderr.write(f"python -m experiments.run_all: error: unrecognized arguments: {' '.join(unknown)}\n")
        return 2
    for mod in ALL:
        t0 = time.perf_counter()
        name = mod.__name__.split(".")[-1]
        print(f"== {name}", flush=True)
        rc = mod.main(argv)
        print(f"== {name}: exit {rc}, {time.perf_counter() - t0:.0f} s", flush=True)
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
