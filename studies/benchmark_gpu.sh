#!/usr/bin/env bash
# The benchmark on one GPU at 1e3-1e6 trajectories, sized to finish in under 8 minutes of wall
# time (a GPU is lent rarely, for 15 minutes in all): jax.devices() first, then every section but
# memory, baselines and compare. Files are rewritten after each section, so a run cut off by the
# timeout keeps what it measured. Needs jax with CUDA (pip install "jax[cuda12]").
#
#   bash studies/benchmark_gpu.sh [OUT] [more benchmark options ...]
#   QUADJAX_BENCH_BATCHES="16 64" bash studies/benchmark_gpu.sh /tmp/gpu_smoke --quick  # CPU smoke test
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
out=${1:-results/benchmark_gpu}
shift || true
read -r -a batches <<< "${QUADJAX_BENCH_BATCHES:-1000 10000 100000 1000000}"
PYTHONPATH="studies${PYTHONPATH:+:$PYTHONPATH}" timeout 30 python -m benchmark.devices
timeout --kill-after=10 430 python studies/benchmark --out "$out" --batches "${batches[@]}" \
  --skip memory baselines compare "$@"
