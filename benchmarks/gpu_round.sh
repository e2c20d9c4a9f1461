#!/usr/bin/env bash
# One device call: the named benchmarks on the GPU, each bounded in time; logs and JSON into $OUT.
# Usage there: [UPDATE_ARGS=..] [ENVS_ARGS=..] [TRAIN_ARGS=..] bash benchmarks/gpu_round.sh "replay update envs train"
source tools/device_setup.sh || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/gpu.txt
python3 -c "import jax, mujoco; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" | tee -a $OUT/gpu.txt
for what in ${1:-replay update envs train}; do
  case $what in
    replay) timeout ${T_REPLAY:-150} python3 -m benchmarks.replay --steps 300 --repeats 3 --out $OUT/replay.json ;;
    update) timeout ${T_UPDATE:-200} python3 -m benchmarks.update ${UPDATE_ARGS:-} --out $OUT/update.json ;;
    envs)   timeout ${T_ENVS:-240} python3 -m benchmarks.envs ${ENVS_ARGS:-} --out $OUT/envs.json ;;
    train)  timeout ${T_TRAIN:-300} python3 -m benchmarks.train ${TRAIN_ARGS:-} --out $OUT/train.json ;;
  esac 2>&1 | grep -v -i warn | tee $OUT/$what.log
done
