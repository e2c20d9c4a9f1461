#!/usr/bin/env bash
# One device call: MJX env speed over physics variants, with XLA's default flags and with command buffers
# that capture while loops and conditionals (CUDA graphs with conditional nodes). Logs and JSON into $OUT.
# Usage there: [DEFAULT_VARIANTS=..] [GRAPH_VARIANTS=..] [TASKS=Lift] [ENVS=1,4096] bash benchmarks/gpu_envs_sweep.sh
source tools/device_setup.sh || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/gpu.txt
GRAPH_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE --xla_gpu_graph_min_graph_size=1"
run() {  # name, XLA_FLAGS, variants, timeout
  XLA_FLAGS="$2" timeout $4 python3 -m benchmarks.envs --no-robosuite --tasks ${TASKS:-Lift} --envs ${ENVS:-1,4096} \
    --steps ${STEPS:-10} --physics "$3" --out $OUT/envs_$1.json 2>&1 | grep -v -i warn | tee $OUT/envs_$1.log
}
run default "" "${DEFAULT_VARIANTS:-iterations=5,ls_iterations=8;iterations=2,ls_iterations=4}" ${T_DEFAULT:-260}
run graphs "$GRAPH_FLAGS" "${GRAPH_VARIANTS:-iterations=5,ls_iterations=8;iterations=10,ls_iterations=50}" ${T_GRAPHS:-260}
