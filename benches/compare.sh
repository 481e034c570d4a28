#!/usr/bin/env bash
# Side-by-side speed rounds: `cargo bench --bench tdr_speed -- no-threads`, then the same updates in JAX
# (benches/jax_tdr.py, benches/jax_policy.py) and PyTorch (benches/torch_tdr.py), ROUNDS times in alternation.
#
#   benches/compare.sh [--one-core CPU] [--rounds N]
#
# --one-core CPU pins every framework to that core with one thread (so another job can use the other cores).
# JAX and PyTorch come from $JAX_PYTHON and $TORCH_PYTHON (default: .venv-ogbench/bin/python for both; the
# scripts' headers say how to install them).
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=2
pin=()
while [ $# -gt 0 ]; do
  case "$1" in
    --one-core) pin=(taskset -c "$2"); export RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
                export XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"; shift 2 ;;
    --rounds) rounds="$2"; shift 2 ;;
    *) echo "compare.sh: unknown argument $1 (use --one-core CPU, --rounds N)" >&2; exit 2 ;;
  esac
done
jax=${JAX_PYTHON:-.venv-ogbench/bin/python}
torch=${TORCH_PYTHON:-.venv-ogbench/bin/python}
# one build: diagnostics rendered to stderr, the artifacts' JSON on stdout
bench=$(cargo bench --bench tdr_speed --no-run --message-format=json-render-diagnostics \
  | grep "\"name\":\"tdr_speed\"" | sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -1)
echo "commit $(git rev-parse --short HEAD), $(nproc) cores, pinned: ${pin[*]:-no}"
for round in $(seq 1 "$rounds"); do
  echo "=== round $round gas-etl $(date -u +%H:%M:%S)"; "${pin[@]}" "$bench" no-threads
  echo "=== round $round jax tdr $(date -u +%H:%M:%S)"; "${pin[@]}" "$jax" benches/jax_tdr.py
  echo "=== round $round jax policy $(date -u +%H:%M:%S)"; "${pin[@]}" "$jax" benches/jax_policy.py
  echo "=== round $round torch tdr $(date -u +%H:%M:%S)"; "${pin[@]}" "$torch" benches/torch_tdr.py
done
echo "=== end $(date -u +%H:%M:%S)"
