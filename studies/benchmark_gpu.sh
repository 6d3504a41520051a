#!/usr/bin/env bash
# The benchmark on one GPU at 1e4-1e6 trajectories, sized to finish in under 8 minutes.
# Needs jax with CUDA (pip install "jax[cuda12]"); run from the repository root.
set -euo pipefail
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
python -c "import jax; print(jax.devices())"
out=${1:-results/benchmark_gpu}
timeout 470 python studies/benchmark.py --out "$out" --batches 1024 10000 100000 1000000 \
  --skip memory baselines
