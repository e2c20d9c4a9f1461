#!/usr/bin/env bash
# One device call: the first end-to-end MJX training run of the CLI (D-SPEAR, 5 seeds, K=64, stopped by its time
# budget after its first chunk), then MJX env speed (both tasks, 4,096 and 1 envs; with VARIANT, Lift at 1 env
# under that physics); logs and CSVs into $OUT.
# Usage there (carry .whl): [T_ENVS=200] [T_E2E=300] [VARIANT=timestep=0.0025,substeps=20] bash benchmarks/gpu_first_e2e.sh
source tools/device_setup.sh || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/gpu.txt
F() { grep -v -i -e warn -e cuda_timer -e "robosuite INFO" -e "Failed to import"; }
start=$(date +%s)
timeout ${T_E2E:-300} python3 -m experiments.lift --backend mjx --algo dspear --seeds 5 --envs-per-seed 64 \
  --steps ${E2E_STEPS:-10000} --warmup 5000 --eval-every 5000 --eval-episodes 10 --time-budget ${E2E_MINUTES:-1} \
  --no-progress --out /tmp/e2e 2>&1 | F | tee $OUT/e2e.log
echo "e2e exit ${PIPESTATUS[0]} after $(( $(date +%s) - start )) s" | tee -a $OUT/e2e.log
cp /tmp/e2e/*.csv /tmp/e2e/config.json $OUT/ 2>/dev/null
timeout ${T_ENVS:-200} python3 -m benchmarks.envs --tasks ${TASKS:-Door,Lift} --envs ${ENVS:-4096,1} --steps 10 --no-robosuite \
  --out $OUT/envs.json 2>&1 | F | tee $OUT/envs.log
[ -n "${VARIANT:-}" ] && timeout 60 python3 -m benchmarks.envs --tasks Lift --envs 1 --steps 10 --no-robosuite \
  --physics "$VARIANT" --out $OUT/envs_variant.json 2>&1 | F | tee -a $OUT/envs.log
ls $OUT
