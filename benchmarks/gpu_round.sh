#!/usr/bin/env bash
# The named benchmarks in one call on a GPU machine, each bounded in time; logs and JSON into OUT_DIR.
#   [UPDATE_ARGS=..] [ENVS_ARGS=..] [TRAIN_ARGS=..] [PROFILE_ARGS=..] bash benchmarks/gpu_round.sh OUT_DIR "replay update envs train profile" [BUNDLE_DIR]
# BUNDLE_DIR: a bundle of tools/offline_bundle.py for a machine without the project's packages (SITE: where it is
# installed, default /tmp/dspear-site). T_<NAME> bounds each benchmark in seconds.
set -uo pipefail
OUT_DIR=${1:?usage: bash benchmarks/gpu_round.sh OUT_DIR "BENCHMARKS" [BUNDLE_DIR]}
SITE=${SITE:-/tmp/dspear-site}
mkdir -p "$OUT_DIR" || exit 1
if [ -n "${3:-}" ]; then
  source tools/offline_env.sh "$3" "$SITE" || { echo "error: installing $3 failed"; exit 1; }
fi
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT_DIR/gpu.txt"
python3 -c "import jax, mujoco; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" | tee -a "$OUT_DIR/gpu.txt"
for what in ${2:-replay update envs train}; do
  case $what in
    replay)  timeout "${T_REPLAY:-150}" python3 -m benchmarks.replay --steps 300 --repeats 3 --out "$OUT_DIR/replay.json" ;;
    update)  timeout "${T_UPDATE:-200}" python3 -m benchmarks.update ${UPDATE_ARGS:-} --out "$OUT_DIR/update.json" ;;
    envs)    timeout "${T_ENVS:-240}" python3 -m benchmarks.envs ${ENVS_ARGS:-} --out "$OUT_DIR/envs.json" ;;
    train)   timeout "${T_TRAIN:-300}" python3 -m benchmarks.train ${TRAIN_ARGS:-} --out "$OUT_DIR/train.json" ;;
    profile) timeout "${T_PROFILE:-240}" python3 -m benchmarks.profile_step ${PROFILE_ARGS:-} --out "$OUT_DIR/profile.json" ;;
    *) echo "error: unknown benchmark $what (replay, update, envs, train, profile)"; exit 2 ;;
  esac 2>&1 | grep -v -i warn | tee "$OUT_DIR/$what.log"
done
