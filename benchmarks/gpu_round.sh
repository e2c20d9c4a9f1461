#!/usr/bin/env bash
# One device call: every benchmark on the GPU, each bounded in time, logs and JSON into $OUT.
# Usage there: bash benchmarks/gpu_round.sh "<which: replay update envs train>"
source tools/device_setup.sh || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/gpu.txt
python3 -c "import jax, mujoco; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" | tee -a $OUT/gpu.txt
for what in ${1:-replay update envs train}; do
  case $what in
    replay) timeout 150 python3 -m benchmarks.replay --steps 500 --repeats 5 --out $OUT/replay.json ;;
    update) timeout 200 python3 -m benchmarks.update --out $OUT/update.json ;;
    envs)   timeout 240 python3 -m benchmarks.envs --envs ${ENVS:-1,64,512,4096} --out $OUT/envs.json ;;
    train)  timeout 300 python3 -m benchmarks.train --runs ${RUNS:-1,5,20} --k ${K:-1,8,64} --out $OUT/train.json ;;
  esac 2>&1 | grep -v -i warn | tee $OUT/$what.log
done
