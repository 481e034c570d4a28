#!/usr/bin/env bash
# Side-by-side speed rounds on this machine: `cargo bench --bench tdr_speed -- no-threads` (gas-etl's autodiff and
# fast trainers), then the same updates in JAX (benches/jax_tdr.py, benches/jax_policy.py) and PyTorch
# (benches/torch_tdr.py), ROUNDS times in alternation, each round on two cores (every framework on its default
# threads) and then on one pinned core (one thread each); at the end, each update's steps/s and its ratios to
# JAX f32, best of the rounds.
#
#   benches/compare.sh [--rounds N] [--quick] [--only two|one] [--core CPU]
#
# --quick: the CPU profile's shapes only (no paper size); --only: one of the two core settings; --core: the core
# the one-core runs are pinned to (default 1). JAX and PyTorch come from $JAX_PYTHON and $TORCH_PYTHON
# (default: .venv-ogbench/bin/python for both; the scripts' headers say how to install them). Say which CPU it
# ran on: the first line prints `lscpu`'s model and the instruction sets the kernels look for.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=2
quick=()
settings=(two one)
core=1
while [ $# -gt 0 ]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --quick) quick=(quick); shift ;;
    --only) settings=("$2"); shift 2 ;;
    --core) core="$2"; shift 2 ;;
    *) echo "compare.sh: unknown argument $1 (use --rounds N, --quick, --only two|one, --core CPU)" >&2; exit 2 ;;
  esac
done
jax=${JAX_PYTHON:-.venv-ogbench/bin/python}
torch=${TORCH_PYTHON:-.venv-ogbench/bin/python}
# one build: diagnostics rendered to stderr, the artifacts' JSON on stdout
bench=$(cargo bench --bench tdr_speed --no-run --message-format=json-render-diagnostics \
  | grep "\"name\":\"tdr_speed\"" | sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -1)
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
model=$(lscpu | sed -n 's/^Model name: *//p')
isa=$(grep -o -w -E 'avx2|fma|avx512f|avx512_bf16|amx_bf16' /proc/cpuinfo | sort -u | tr '\n' ' ')
echo "commit $(git rev-parse --short HEAD), $(nproc) cores, CPU: $model; $isa"
for round in $(seq 1 "$rounds"); do
  for setting in "${settings[@]}"; do
    pin=()
    if [ "$setting" = one ]; then
      pin=(env RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
        XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" taskset -c "$core")
    fi
    f="$out/$setting-$round"
    echo "=== round $round, $setting core(s): gas-etl $(date -u +%H:%M:%S)"
    "${pin[@]}" "$bench" no-threads "${quick[@]}" | tee "$f.gas"
    echo "=== round $round, $setting core(s): jax tdr $(date -u +%H:%M:%S)"
    "${pin[@]}" "$jax" benches/jax_tdr.py "${quick[@]}" | tee "$f.jaxtdr"
    echo "=== round $round, $setting core(s): jax policy $(date -u +%H:%M:%S)"
    "${pin[@]}" "$jax" benches/jax_policy.py "${quick[@]}" | tee "$f.jaxpol"
    echo "=== round $round, $setting core(s): torch tdr $(date -u +%H:%M:%S)"
    "${pin[@]}" "$torch" benches/torch_tdr.py "${quick[@]}" | tee "$f.torch" || echo "(PyTorch did not run)"
  done
done
echo "=== end $(date -u +%H:%M:%S)"

# The summary: per core setting and update, the best steps/s over the rounds of gas-etl's autodiff trainer (at
# its default threads) and fast trainer (best of one thread and every core), each in f32 and, where the CPU has
# bf16 units, bf16; JAX f32; and the ratios to JAX (best/JAX: gas-etl's best of the four).
summary() {
  local setting=$1
  awk -v setting="$setting" '
    function key(line) {
      if (line ~ /TDR paper|^  paper 512x3/) return "TDR, paper 512×3, batch 1024"
      if (line ~ /TDR cpu profile|^  cpu profile 256x2, batch 256 +[0-9]/) return "TDR, CPU profile 256×2, batch 256"
      if (line ~ /paper.*obs 29|paper 512x3.*obs 29/) return "policy, paper, ant"
      if (line ~ /cpu profile.*obs 29/) return "policy, CPU profile, ant"
      if (line ~ /wide.*obs 40/) return "policy 512×3, batch 256, scene"
      return ""
    }
    function best(a, k, v) { if (!(k in a) || v + 0 > a[k] + 0) a[k] = v }
    FILENAME ~ /\.gas$/ {
      if ($0 ~ /fast trainer:/) {
        split($0, p, "fast trainer: *"); split(p[2], q, " ")
        one = q[1]; all = q[6]
        v = (one + 0 > all + 0) ? one : all
        if (prev_prec == "f32") best(fast, prev_key, v); else if (prev_prec != "") best(fastb, prev_key, v)
        next
      }
      if ($0 ~ /^  (TDR|policy) .*steps\/s/) {
        k = key($0); prev_key = k; prev_prec = ""
        if (k == "") next
        n = split($0, w, " "); prec = ""
        for (i = 1; i <= n; i++) if (w[i] == "steps/s") { v = w[i - 1]; prec = w[i - 2]; break }
        prev_prec = prec
        if (prec == "f32") best(auto, k, v); else { best(bf16, k, v); bf16name = prec }
        keys[k] = 1
      }
      next
    }
    FILENAME ~ /\.jax(tdr|pol)$/ {
      if ($0 !~ /steps\/s/) next
      if (FILENAME ~ /jaxtdr$/) k = ($0 ~ /paper/) ? "TDR, paper 512×3, batch 1024" : "TDR, CPU profile 256×2, batch 256"
      else if ($0 ~ /obs 29/) k = ($0 ~ /paper/) ? "policy, paper, ant" : "policy, CPU profile, ant"
      else if ($0 ~ /wide/) k = "policy 512×3, batch 256, scene"
      else next
      n = split($0, w, " "); best(jax, k, w[n - 1]); keys[k] = 1
    }
    END {
      printf "%s core(s), best of the rounds (steps/s; × JAX f32):\n", setting
      printf "  %-36s %10s %10s %10s %10s %10s %9s %9s %9s\n", "update", "autodiff", "fast", "bf16", "fast bf16", "JAX", "fast/JAX", "auto/JAX", "best/JAX"
      split("TDR, paper 512×3, batch 1024|TDR, CPU profile 256×2, batch 256|policy, paper, ant|policy, CPU profile, ant|policy 512×3, batch 256, scene", order, "|")
      for (i = 1; i <= 5; i++) {
        k = order[i]; if (!(k in keys)) continue
        j = (k in jax) ? jax[k] : ""
        top = 0
        if (k in auto && auto[k] + 0 > top) top = auto[k] + 0
        if (k in fast && fast[k] + 0 > top) top = fast[k] + 0
        if (k in bf16 && bf16[k] + 0 > top) top = bf16[k] + 0
        if (k in fastb && fastb[k] + 0 > top) top = fastb[k] + 0
        printf "  %-36s %10s %10s %10s %10s %10s %9s %9s %9s\n", k, (k in auto) ? auto[k] : "—", (k in fast) ? fast[k] : "—",
          (k in bf16) ? bf16[k] : "—", (k in fastb) ? fastb[k] : "—", (j != "") ? j : "—",
          (j != "" && (k in fast)) ? sprintf("%.2f×", fast[k] / j) : "—",
          (j != "" && (k in auto)) ? sprintf("%.2f×", auto[k] / j) : "—",
          (j != "" && top > 0) ? sprintf("%.2f×", top / j) : "—"
      }
    }' "$out/$setting"-*.gas "$out/$setting"-*.jaxtdr "$out/$setting"-*.jaxpol
}
for setting in "${settings[@]}"; do summary "$setting"; done
