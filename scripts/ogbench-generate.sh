#!/usr/bin/env bash
# Regenerate an OGBench dataset offline with OGBench's own generator and the official recipe.
#
#   scripts/ogbench-generate.sh NAME [--out DIR] [--episodes N] [--shards K]
#   scripts/ogbench-generate.sh --setup          # only create/refresh the venv
#   scripts/ogbench-generate.sh --list           # print the recipe table
#
# Writes DIR/NAME.npz and DIR/NAME-val.npz (DIR defaults to ./datasets) and prints their sha256.
#
# How:
#   1. venv: ${GAS_VENV:-<repo>/.venv-ogbench}, made with `python3 -m venv`; packages from
#      python/requirements-ogbench.txt (ogbench==1.2.2 and everything pip resolved for it, pinned) and
#      python/requirements-test.txt (numpy, pyarrow). A venv that already has ogbench 1.2.2 is reused.
#   2. sdist: `pip download --no-deps --no-binary :all: ogbench==1.2.2` into
#      ${GAS_OGBENCH_CACHE:-${XDG_CACHE_HOME:-~/.cache}/gas-etl/ogbench}, unpacked there; the generators
#      are its data_gen_scripts/generate_locomaze.py and generate_manipspace.py.
#   3. recipe: the table below, copied from the sdist's data_gen_scripts/commands.sh ("Commands to
#      reproduce datasets"). At run time the table row is checked against that file's line for NAME,
#      and the script stops if they differ.
#   4. one generator call writes train (num_episodes) and val (num_episodes // 10) together, exactly as
#      the official files were made. --episodes N overrides the train count (val = N // 10; for N < 10 a
#      second one-episode call supplies the single val episode). The generators are not seeded (their
#      --seed flag only seeds the JAX expert), so files are not bit-identical run to run.
#
#   5. --shards K runs K generator processes side by side (one per core), each making 1/K of the train and
#      val episodes, and merges them in shard order into the official layout (the same keys, episode after
#      episode). The merge checks that every shard has the same keys, dtypes and widths, and episode lengths
#      the recipe allows, and writes nothing if they do not.
#   6. the files are written in a hidden temp folder inside DIR and renamed into place only after the layout
#      check, so a run killed half-way leaves no NAME.npz behind. DIR/NAME.provenance.json records the recipe,
#      the ogbench version, the expert checkpoint and its sha256, the wall time and the output checksums.
#
# generate_locomaze.py imports OGBench's JAX agents at the top even for PointMaze, which never uses
# them; for pointmaze the script puts three stand-in modules (agents.SACAgent,
# utils.evaluation.supply_rng, utils.flax_utils.restore_agent) on PYTHONPATH instead of installing JAX.
# antmaze-* rolls out a pretrained Ant expert: the folder GAS_OGBENCH_EXPERTS (default: <repo>/experts, which
# holds the one gas-etl uses, see experts/README.md) must hold ant/flags.json and ant/params_<step>.pkl; the
# step is read from the file name (the recipe's 400000 when several are there). The sdist's impls/ goes on
# PYTHONPATH and the JAX side is installed pinned from python/requirements-ogbench-jax.txt.
#
# Environment: MUJOCO_GL defaults to egl (osmesa does not work on these machines).
set -euo pipefail

die() { echo "ogbench-generate: error: $*" >&2; exit 1; }
log() { echo "ogbench-generate: $*" >&2; }

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO_ROOT="$(cd "$SCRIPT_DIR/.." && pwd)"
OGBENCH_VERSION=1.2.2
VENV="${GAS_VENV:-$REPO_ROOT/.venv-ogbench}"
CACHE="${GAS_OGBENCH_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/gas-etl/ogbench}"
REQ_OGBENCH="$REPO_ROOT/python/requirements-ogbench.txt"
REQ_TEST="$REPO_ROOT/python/requirements-test.txt"
REQ_JAX="$REPO_ROOT/python/requirements-ogbench-jax.txt"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
export PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-$MUJOCO_GL}"

# ---------------------------------------------------------------------------------------------------
# Official recipe, from ogbench-1.2.2/data_gen_scripts/commands.sh.
# NAME | generator | --env_name | --dataset_type | --num_episodes | --max_episode_steps | extra flags
RECIPES='
pointmaze-medium-navigate-v0|locomaze|pointmaze-medium-v0|navigate|1000|1001|--noise=0.5
pointmaze-large-navigate-v0|locomaze|pointmaze-large-v0|navigate|1000|1001|--noise=0.5
pointmaze-giant-navigate-v0|locomaze|pointmaze-giant-v0|navigate|500|2001|--noise=0.5
pointmaze-teleport-navigate-v0|locomaze|pointmaze-teleport-v0|navigate|1000|1001|--noise=0.5
pointmaze-medium-stitch-v0|locomaze|pointmaze-medium-v0|stitch|5000|201|--noise=0.5
pointmaze-large-stitch-v0|locomaze|pointmaze-large-v0|stitch|5000|201|--noise=0.5
pointmaze-giant-stitch-v0|locomaze|pointmaze-giant-v0|stitch|5000|201|--noise=0.5
pointmaze-teleport-stitch-v0|locomaze|pointmaze-teleport-v0|stitch|5000|201|--noise=0.5
antmaze-medium-navigate-v0|locomaze|antmaze-medium-v0|navigate|1000|1001|--restore_path=experts/ant --restore_epoch=400000
antmaze-large-navigate-v0|locomaze|antmaze-large-v0|navigate|1000|1001|--restore_path=experts/ant --restore_epoch=400000
antmaze-giant-navigate-v0|locomaze|antmaze-giant-v0|navigate|500|2001|--restore_path=experts/ant --restore_epoch=400000
antmaze-teleport-navigate-v0|locomaze|antmaze-teleport-v0|navigate|1000|1001|--restore_path=experts/ant --restore_epoch=400000
antmaze-medium-stitch-v0|locomaze|antmaze-medium-v0|stitch|5000|201|--restore_path=experts/ant --restore_epoch=400000
antmaze-large-stitch-v0|locomaze|antmaze-large-v0|stitch|5000|201|--restore_path=experts/ant --restore_epoch=400000
antmaze-giant-stitch-v0|locomaze|antmaze-giant-v0|stitch|5000|201|--restore_path=experts/ant --restore_epoch=400000
antmaze-teleport-stitch-v0|locomaze|antmaze-teleport-v0|stitch|5000|201|--restore_path=experts/ant --restore_epoch=400000
antmaze-medium-explore-v0|locomaze|antmaze-medium-v0|explore|10000|501|--noise=1.0 --restore_path=experts/ant --restore_epoch=400000
antmaze-large-explore-v0|locomaze|antmaze-large-v0|explore|10000|501|--noise=1.0 --restore_path=experts/ant --restore_epoch=400000
antmaze-teleport-explore-v0|locomaze|antmaze-teleport-v0|explore|10000|501|--noise=1.0 --restore_path=experts/ant --restore_epoch=400000
cube-single-play-v0|manipspace|cube-single-v0|play|1000|1001|
cube-double-play-v0|manipspace|cube-double-v0|play|1000|1001|
cube-triple-play-v0|manipspace|cube-triple-v0|play|3000|1001|
cube-quadruple-play-v0|manipspace|cube-quadruple-v0|play|5000|1001|
cube-single-noisy-v0|manipspace|cube-single-v0|noisy|1000|1001|--p_random_action=0.1
cube-double-noisy-v0|manipspace|cube-double-v0|noisy|1000|1001|--p_random_action=0.1
cube-triple-noisy-v0|manipspace|cube-triple-v0|noisy|3000|1001|--p_random_action=0.1
cube-quadruple-noisy-v0|manipspace|cube-quadruple-v0|noisy|5000|1001|--p_random_action=0.1
scene-play-v0|manipspace|scene-v0|play|1000|1001|
scene-noisy-v0|manipspace|scene-v0|noisy|1000|1001|--p_random_action=0.1
puzzle-3x3-play-v0|manipspace|puzzle-3x3-v0|play|1000|1001|
puzzle-4x4-play-v0|manipspace|puzzle-4x4-v0|play|1000|1001|
puzzle-4x5-play-v0|manipspace|puzzle-4x5-v0|play|3000|1001|
puzzle-4x6-play-v0|manipspace|puzzle-4x6-v0|play|5000|1001|
puzzle-3x3-noisy-v0|manipspace|puzzle-3x3-v0|noisy|1000|1001|--p_random_action=0.2
puzzle-4x4-noisy-v0|manipspace|puzzle-4x4-v0|noisy|1000|1001|--p_random_action=0.2
puzzle-4x5-noisy-v0|manipspace|puzzle-4x5-v0|noisy|3000|1001|--p_random_action=0.2
puzzle-4x6-noisy-v0|manipspace|puzzle-4x6-v0|noisy|5000|1001|--p_random_action=0.2
'

usage() {
  cat >&2 <<EOF
usage: scripts/ogbench-generate.sh NAME [--out DIR] [--episodes N] [--shards K]
       scripts/ogbench-generate.sh --setup | --list
  NAME          OGBench dataset name, e.g. pointmaze-medium-stitch-v0 (see --list)
  --out DIR     output folder (default: ./datasets); writes DIR/NAME.npz and DIR/NAME-val.npz
  --episodes N  train episodes instead of the official count (val = N/10, at least 1)
  --shards K    run K generators in parallel and merge them (N must be a multiple of 10*K)
  --setup       only create/refresh the venv (\$GAS_VENV, default .venv-ogbench) and exit
  --list        print the recipe table and exit
EOF
}

NAME="" OUT="./datasets" EPISODES="" SHARDS=1 SETUP_ONLY=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) usage; exit 0 ;;
    --list) echo "$RECIPES" | sed '/^$/d' | tr '|' '\t'; exit 0 ;;
    --setup) SETUP_ONLY=1; shift ;;
    --out) [[ $# -ge 2 ]] || die "--out needs a folder"; OUT="$2"; shift 2 ;;
    --out=*) OUT="${1#--out=}"; shift ;;
    --episodes) [[ $# -ge 2 ]] || die "--episodes needs a number"; EPISODES="$2"; shift 2 ;;
    --episodes=*) EPISODES="${1#--episodes=}"; shift ;;
    --shards) [[ $# -ge 2 ]] || die "--shards needs a number"; SHARDS="$2"; shift 2 ;;
    --shards=*) SHARDS="${1#--shards=}"; shift ;;
    -*) usage; die "unknown option: $1" ;;
    *) [[ -z "$NAME" ]] || die "only one NAME allowed (got '$NAME' and '$1')"; NAME="$1"; shift ;;
  esac
done
if [[ $SETUP_ONLY -eq 0 ]]; then
  [[ -n "$NAME" ]] || { usage; die "missing NAME"; }
  if [[ -n "$EPISODES" ]] && ! [[ "$EPISODES" =~ ^[1-9][0-9]*$ ]]; then
    die "--episodes must be a positive integer, got '$EPISODES'"
  fi
  ROW="$(echo "$RECIPES" | awk -F'|' -v n="$NAME" '$1 == n')"
  [[ -n "$ROW" ]] || die "no recipe for '$NAME'. Known datasets (scripts/ogbench-generate.sh --list):
$(echo "$RECIPES" | sed '/^$/d' | cut -d'|' -f1 | paste -sd' ')"
  IFS='|' read -r _ GEN ENV_NAME DTYPE OFF_EPISODES MAX_STEPS EXTRA <<<"$ROW"
  [[ "$SHARDS" =~ ^[1-9][0-9]*$ ]] || die "--shards must be a positive integer, got '$SHARDS'"
  if (( SHARDS > 1 )) && (( ${EPISODES:-$OFF_EPISODES} % (10 * SHARDS) != 0 )); then
    die "--shards $SHARDS needs a train episode count that is a multiple of $(( 10 * SHARDS )) (each shard makes
  N/K train and N/(10K) val episodes, as one call would); got ${EPISODES:-$OFF_EPISODES}"
  fi
  if [[ "$ENV_NAME" == antmaze-* ]]; then
    EXPERTS="${GAS_OGBENCH_EXPERTS:-$REPO_ROOT/experts}"
    EXPERT_EPOCH="$(grep -oE -- '--restore_epoch=[0-9]+' <<<"$EXTRA" | cut -d= -f2)"
    [[ -d "$EXPERTS/ant" ]] || die "$NAME needs the Ant expert: no folder $EXPERTS/ant. Expected
  $EXPERTS/ant/flags.json and $EXPERTS/ant/params_<step>.pkl (e.g. params_$EXPERT_EPOCH.pkl), as in OGBench's
  experts.tar.gz or this repository's experts/. Set GAS_OGBENCH_EXPERTS to the folder that holds ant/."
    [[ -f "$EXPERTS/ant/flags.json" ]] || die "the Ant expert folder $EXPERTS/ant has no flags.json (the training
  run's flags, which hold the agent config). Expected $EXPERTS/ant/flags.json and $EXPERTS/ant/params_<step>.pkl."
    if [[ -f "$EXPERTS/ant/params_$EXPERT_EPOCH.pkl" ]]; then
      EXPERT_STEP="$EXPERT_EPOCH"
    else
      EXPERT_STEP="$(find "$EXPERTS/ant" -maxdepth 1 -name 'params_*.pkl' -printf '%f\n' \
        | sed -nE 's/^params_([0-9]+)\.pkl$/\1/p' | sort -n | tail -n1)"
      [[ -n "$EXPERT_STEP" ]] || die "the Ant expert folder $EXPERTS/ant has no params_<step>.pkl checkpoint
  (expected $EXPERTS/ant/params_$EXPERT_EPOCH.pkl, the recipe's step)."
      log "warning: no params_$EXPERT_EPOCH.pkl in $EXPERTS/ant; using params_$EXPERT_STEP.pkl, short of the recipe's $EXPERT_EPOCH steps"
    fi
    EXPERTS="$(cd "$EXPERTS" && pwd)"
    EXPERT_PKL="$EXPERTS/ant/params_$EXPERT_STEP.pkl"
  fi
fi

command -v python3 >/dev/null || die "python3 not found"
T0=$SECONDS

# --- 1. venv ---------------------------------------------------------------------------------------
VPY="$VENV/bin/python"
has_ogbench() {
  [[ -x "$VPY" ]] && "$VPY" - "$OGBENCH_VERSION" <<'EOF' 2>/dev/null
import sys, importlib.metadata as m
sys.exit(0 if m.version("ogbench") == sys.argv[1] else 1)
EOF
}
if has_ogbench; then
  log "reusing venv $VENV (ogbench $OGBENCH_VERSION)"
else
  if [[ ! -x "$VPY" ]]; then
    log "creating venv $VENV"
    python3 -m venv "$VENV" || die "python3 -m venv $VENV failed (on Debian: apt-get install python3-venv)"
  fi
  if [[ -f "$REQ_OGBENCH" ]]; then
    log "installing pinned packages from ${REQ_OGBENCH#"$REPO_ROOT"/}"
    "$VPY" -m pip install --disable-pip-version-check -q -r "$REQ_OGBENCH" \
      || die "pip install -r $REQ_OGBENCH failed"
  else
    log "installing ogbench==$OGBENCH_VERSION (no $REQ_OGBENCH to pin from)"
    "$VPY" -m pip install --disable-pip-version-check -q "ogbench==$OGBENCH_VERSION" tqdm absl-py \
      || die "pip install ogbench==$OGBENCH_VERSION failed"
  fi
  has_ogbench || die "venv $VENV still lacks ogbench $OGBENCH_VERSION after install"
fi
if [[ -f "$REQ_TEST" ]] && ! "$VPY" -c 'import pyarrow, numpy' 2>/dev/null; then
  log "installing ${REQ_TEST#"$REPO_ROOT"/}"
  "$VPY" -m pip install --disable-pip-version-check -q -r "$REQ_TEST" || die "pip install -r $REQ_TEST failed"
fi
"$VPY" -c 'import ogbench, tqdm, absl, gymnasium, mujoco, numpy' \
  || die "the venv $VENV cannot import ogbench/tqdm/absl/gymnasium/mujoco/numpy (MUJOCO_GL=$MUJOCO_GL; egl works here, osmesa does not)"

# --- 2. sdist --------------------------------------------------------------------------------------
SDIST_DIR="$CACHE/ogbench-$OGBENCH_VERSION"
GEN_DIR="$SDIST_DIR/data_gen_scripts"
if [[ ! -f "$GEN_DIR/commands.sh" ]]; then
  mkdir -p "$CACHE"
  TARBALL="$CACHE/ogbench-$OGBENCH_VERSION.tar.gz"
  if [[ ! -f "$TARBALL" ]]; then
    log "downloading the ogbench $OGBENCH_VERSION sdist into $CACHE"
    "$VPY" -m pip download --disable-pip-version-check -q --no-deps --no-binary :all: \
      "ogbench==$OGBENCH_VERSION" -d "$CACHE" || die "pip download of the ogbench==$OGBENCH_VERSION sdist failed"
  fi
  [[ -f "$TARBALL" ]] || die "expected $TARBALL after pip download"
  rm -rf "$SDIST_DIR"
  tar -xzf "$TARBALL" -C "$CACHE" "ogbench-$OGBENCH_VERSION/data_gen_scripts" "ogbench-$OGBENCH_VERSION/impls" \
    || die "could not unpack data_gen_scripts/ from $TARBALL"
fi
for f in commands.sh generate_locomaze.py generate_manipspace.py; do
  [[ -f "$GEN_DIR/$f" ]] || die "$GEN_DIR/$f missing from the sdist"
done

if [[ $SETUP_ONLY -eq 1 ]]; then
  log "setup done: venv $VENV, generators in $GEN_DIR"
  exit 0
fi

# --- 3. recipe check against the sdist's commands.sh ------------------------------------------------
OFFICIAL="$(awk -v h="# $NAME" '$0 == h { getline; print; exit }' "$GEN_DIR/commands.sh")"
[[ -n "$OFFICIAL" ]] || die "'$NAME' has no command in $GEN_DIR/commands.sh"
official_flag() { # value of --$1 in the official line, empty if absent
  grep -oE -- "--$1=[^ ]+" <<<"$OFFICIAL" | head -n1 | cut -d= -f2- || true
}
[[ "$OFFICIAL" == "python generate_$GEN.py "* ]] || die "commands.sh uses another generator for $NAME: $OFFICIAL"
for pair in "env_name=$ENV_NAME" "dataset_type=$DTYPE" "num_episodes=$OFF_EPISODES" "max_episode_steps=$MAX_STEPS"; do
  key="${pair%%=*}" want="${pair#*=}" got="$(official_flag "${pair%%=*}")"
  [[ "$got" == "$want" ]] || die "recipe table disagrees with commands.sh for $NAME: --$key=$want here, '$got' there"
done
for flag in $EXTRA; do
  key="${flag%%=*}"; key="${key#--}"
  [[ "$(official_flag "$key")" == "${flag#*=}" ]] || die "recipe table disagrees with commands.sh for $NAME on $flag"
done
for key in noise p_random_action restore_path restore_epoch; do
  got="$(official_flag "$key")"
  [[ -z "$got" || " $EXTRA " == *" --$key=$got "* ]] || die "commands.sh has --$key=$got for $NAME, missing from the table"
done
log "official: $OFFICIAL"

TRAIN_EPISODES="${EPISODES:-$OFF_EPISODES}"
VAL_EPISODES=$(( TRAIN_EPISODES / 10 ))
(( VAL_EPISODES >= 1 )) || VAL_EPISODES=1

# --- 4. generate -----------------------------------------------------------------------------------
mkdir -p "$OUT" || die "cannot create output folder $OUT"
OUT="$(cd "$OUT" && pwd)"
WORK="$(mktemp -d "$OUT/.ogbench-gen.XXXXXX")" || die "cannot make a temp folder in $OUT"
# On any exit (a die, Ctrl-C, SIGTERM): stop the generators this run started and drop the temp folder. The
# generators run in the background and the script waits for them, so a signal is acted on at once.
trap 'pkill -TERM -f -- "--save_path=$WORK/" 2>/dev/null || true; rm -rf "$WORK"' EXIT
trap 'exit 143' INT TERM

PYPATH_EXTRA=""
if [[ "$GEN" == locomaze && "$ENV_NAME" == pointmaze-* ]]; then
  # Stand-ins for the JAX agent modules that generate_locomaze.py imports but PointMaze never uses.
  STUB="$WORK/stubs"
  mkdir -p "$STUB/agents" "$STUB/utils"
  cat >"$STUB/agents/__init__.py" <<'EOF'
class SACAgent:  # stand-in: PointMaze uses a scripted oracle, never the SAC expert
    @classmethod
    def create(cls, *args, **kwargs):
        raise RuntimeError('stand-in SACAgent: the JAX expert is not available')
EOF
  : >"$STUB/utils/__init__.py"
  cat >"$STUB/utils/evaluation.py" <<'EOF'
def supply_rng(*args, **kwargs):
    raise RuntimeError('stand-in supply_rng: the JAX expert is not available')
EOF
  cat >"$STUB/utils/flax_utils.py" <<'EOF'
def restore_agent(*args, **kwargs):
    raise RuntimeError('stand-in restore_agent: the JAX expert is not available')
EOF
  PYPATH_EXTRA="$STUB"
elif [[ "$GEN" == locomaze ]]; then
  # antmaze: the real agents from the sdist's impls/, the pinned JAX stack, the expert checked above.
  if ! "$VPY" -c 'import jax, flax, distrax, ml_collections, optax' 2>/dev/null; then
    log "installing the pinned JAX side for the Ant expert (${REQ_JAX#"$REPO_ROOT"/})"
    "$VPY" -m pip install --disable-pip-version-check -q -r "$REQ_JAX" || die "pip install -r $REQ_JAX failed"
  fi
  PYPATH_EXTRA="$SDIST_DIR/impls"
  EXTRA="${EXTRA//--restore_path=experts\/ant/--restore_path=$EXPERTS/ant}"
  EXTRA="${EXTRA//--restore_epoch=$EXPERT_EPOCH/--restore_epoch=$EXPERT_STEP}"
  log "expert: $EXPERT_PKL (step $EXPERT_STEP)"
fi

run_generator() { # $1 = num_episodes, $2 = save path (the generator also writes ${2%.npz}-val.npz), $3 = log
  local cmd=("$VPY" "generate_$GEN.py" "--env_name=$ENV_NAME" "--save_path=$2" "--dataset_type=$DTYPE"
             "--num_episodes=$1" "--max_episode_steps=$MAX_STEPS")
  # shellcheck disable=SC2206  # EXTRA is a space-separated flag list without spaces inside flags
  cmd+=($EXTRA)
  log "running (in $GEN_DIR): ${cmd[*]:1}"
  local log_file="${3:-/dev/stderr}"
  ( cd "$GEN_DIR" && PYTHONPATH="${PYPATH_EXTRA:+$PYPATH_EXTRA:}${PYTHONPATH:-}" exec "${cmd[@]}" ) >>"$log_file" 2>&1 &
  if ! wait $!; then
    [[ -z "${3:-}" ]] || tail -n 20 "$3" | tr '\r' '\n' | tail -n 20 >&2
    die "generator failed for $NAME (MUJOCO_GL=$MUJOCO_GL): ${cmd[*]:1}"
  fi
  [[ -f "$2" && -f "${2%.npz}-val.npz" ]] || die "generator did not write $2 and its -val file"
}

if (( SHARDS > 1 )); then
  # K generators side by side, each with its own log; progress is the last tqdm line of each.
  PIDS=()
  for (( i = 0; i < SHARDS; i++ )); do
    mkdir -p "$WORK/shard$i"
    : >"$WORK/shard$i.log"
    run_generator $(( TRAIN_EPISODES / SHARDS )) "$WORK/shard$i/$NAME.npz" "$WORK/shard$i.log" &
    PIDS+=($!)
  done
  trap 'kill "${PIDS[@]}" 2>/dev/null || true; pkill -TERM -f -- "--save_path=$WORK/" 2>/dev/null || true; rm -rf "$WORK"' EXIT
  while :; do
    running=0
    for pid in "${PIDS[@]}"; do kill -0 "$pid" 2>/dev/null && running=1; done
    (( running )) || break
    line=""
    for (( i = 0; i < SHARDS; i++ )); do
      line+=" | shard $i: $(tr '\r' '\n' <"$WORK/shard$i.log" 2>/dev/null | grep -oE '[0-9]+/[0-9]+ \[[^]]*\]' | tail -n1 || true)"
    done
    log "progress after $(( SECONDS - T0 ))s${line}"
    sleep 60 & wait $! || true
  done
  for pid in "${PIDS[@]}"; do wait "$pid" || die "a shard of $NAME failed (see the error above)"; done
  log "merging $SHARDS shards"
  SHARD_ARGS=()
  for (( i = 0; i < SHARDS; i++ )); do SHARD_ARGS+=("$WORK/shard$i/$NAME.npz"); done
  "$VPY" "$REPO_ROOT/python/merge_shards.py" --out "$WORK/$NAME.npz" --max-episode-steps "$MAX_STEPS" "${SHARD_ARGS[@]}" \
    || die "the shards of $NAME do not merge (see the error above); nothing was written"
elif (( TRAIN_EPISODES >= 10 )); then
  # One official call: the generator writes train (N episodes) and val (N // 10) together.
  run_generator "$TRAIN_EPISODES" "$WORK/$NAME.npz"
else
  # N // 10 would be 0 val episodes: take the single val episode from a second one-episode call.
  run_generator "$TRAIN_EPISODES" "$WORK/$NAME.npz"
  mkdir -p "$WORK/val"
  run_generator 1 "$WORK/val/$NAME.npz"
  mv -f "$WORK/val/$NAME.npz" "$WORK/$NAME-val.npz"
fi
# Check the layout before publishing: keys, row counts, one terminal per episode.
"$VPY" - "$WORK/$NAME.npz" "$TRAIN_EPISODES" "$WORK/$NAME-val.npz" "$VAL_EPISODES" "$MAX_STEPS" <<'EOF' \
  || die "generated files failed the layout check"
import sys
import numpy as np
steps = int(sys.argv[5])
for path, episodes in [(sys.argv[1], int(sys.argv[2])), (sys.argv[3], int(sys.argv[4]))]:
    with np.load(path) as d:
        keys = sorted(d.files)
        missing = {'observations', 'actions', 'terminals', 'qpos', 'qvel'} - set(keys)
        if missing:
            sys.exit(f'{path}: missing keys {sorted(missing)}')
        rows = {k: d[k].shape[0] for k in keys}
        if set(rows.values()) != {episodes * steps}:
            sys.exit(f'{path}: expected {episodes}*{steps}={episodes * steps} rows, got {rows}')
        ends = int(d['terminals'].sum())
        if ends != episodes:
            sys.exit(f'{path}: expected {episodes} terminals, got {ends}')
        shapes = ', '.join(f'{k} {d[k].shape} {d[k].dtype}' for k in keys)
        print(f'ogbench-generate: ok {path.rsplit("/", 1)[-1]}: {episodes} episodes x {steps} steps; {shapes}',
              file=sys.stderr)
EOF

# Provenance beside the files: the recipe, the generator, the expert, the time and the checksums.
"$VPY" - "$WORK/$NAME.provenance.json" <<EOF || die "could not write the provenance file"
import hashlib, json, sys
def sha(p):
    h = hashlib.sha256()
    with open(p, 'rb') as f:
        for b in iter(lambda: f.read(1 << 20), b''):
            h.update(b)
    return h.hexdigest()
expert = "${EXPERT_PKL:-}"
doc = {
    'dataset': "$NAME",
    'generator': "generate_$GEN.py (ogbench $OGBENCH_VERSION sdist)",
    'official_command': """$OFFICIAL""",
    'train_episodes': $TRAIN_EPISODES,
    'val_episodes': $VAL_EPISODES,
    'shards': $SHARDS,
    'expert': None if not expert else {'checkpoint': expert, 'step': int("${EXPERT_STEP:-0}"), 'sha256': sha(expert)},
    'wall_seconds': $(( SECONDS - T0 )),
    'sha256': {"$NAME.npz": sha("$WORK/$NAME.npz"), "$NAME-val.npz": sha("$WORK/$NAME-val.npz")},
}
with open(sys.argv[1], 'w') as f:
    json.dump(doc, f, indent=2)
    f.write('\n')
EOF

# Publish: val first, the train file (the one users point at) last, provenance after it.
mv -f "$WORK/$NAME-val.npz" "$OUT/$NAME-val.npz"
mv -f "$WORK/$NAME.npz" "$OUT/$NAME.npz"
mv -f "$WORK/$NAME.provenance.json" "$OUT/$NAME.provenance.json"
(cd "$OUT" && sha256sum "$NAME.npz" "$NAME-val.npz")
log "done in $(( SECONDS - T0 ))s: $OUT/$NAME.npz ($TRAIN_EPISODES episodes), $OUT/$NAME-val.npz ($VAL_EPISODES)"
