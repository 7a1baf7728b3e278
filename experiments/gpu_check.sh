#!/usr/bin/env bash
# The accelerator benchmark, prepared for when a GPU is available: 10^6 rollouts x 10^4 steps
# (the benchmark's workload: book arm, classical PD, float32), the cost alone and its forward-mode
# gradient, with JAX's own sin/cos on the device (JAXARM_TRIG=native, what "auto" picks off the CPU)
# and, for comparison, jaxarm's arithmetic sin/cos (the CPU's fast path).  Each configuration runs in
# its own process and is limited to LIMIT seconds; expected well under 5 minutes on one GPU.
#
#   bash experiments/gpu_check.sh                       # writes experiments/output/bench_gpu/
#   BATCH=20000 STEPS=1000 bash experiments/gpu_check.sh  # a small run (e.g. to try it on a CPU)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
BATCH=${BATCH:-1000000}
STEPS=${STEPS:-10000}
CHUNK=${CHUNK:-$BATCH}      # one chunk: the whole batch on the device at once (about 0.5 GB of carry)
LIMIT=${LIMIT:-240}
OUT=${OUT:-experiments/output/bench_gpu}
"$PY" -c "import jax, jaxlib; print('jax', jax.__version__, 'jaxlib', jaxlib.__version__, 'devices', jax.devices())"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
for trig in native arithmetic; do
  modes="forward grad_forward"
  [ "$trig" = arithmetic ] && modes="forward"
  echo "== sin/cos: $trig; $BATCH rollouts x $STEPS steps; modes: $modes"
  JAXARM_TRIG=$trig timeout "$LIMIT" "$PY" -m experiments.bench --batches "$BATCH" --steps "$STEPS" \
    --modes $modes --dtypes float32 --chunk "$CHUNK" --repeats 1 --numpy-batch 64 \
    --arm-batch 0 --public-batch 0 --out "$OUT/$trig" || echo "($trig: stopped, exit $?)"
done
