#!/usr/bin/env bash
# One device call of a results run: start (or, on a machine still warm from the last call, resume) a sweep within
# the call's time limit, then copy its small outputs (CSVs, config, tables, figures; not the checkpoints, which
# hold the replays) under $OUT/<name>. Exit status 3: stopped by the time budget, call again to continue.
# Usage there (carry .whl, built here by `python tools/device_bundle.py`):
#   SWEEP_ARGS="--envs Lift --algos dspear,sac,td3,ddpg --seeds 5 --envs-per-seed 64" MINUTES=8 \
#     bash experiments/gpu_results.sh table
# then, here: copy $OUT/<name>/<env> to experiments/results/<name>/<env> and run python -m experiments.paper.
source tools/device_setup.sh || exit 1
NAME=${1:?name of the results folder: table, ablation or envs_per_seed/k<K>}
DIR=/tmp/results/$NAME
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/gpu.txt
RESUME=""
[ -d "$DIR" ] && RESUME=--resume
python3 -m experiments.sweep --out "$DIR" ${SWEEP_ARGS:-} --time-budget "${MINUTES:-8}" --no-progress $RESUME \
  2>&1 | grep -v -i -e warn -e "robosuite INFO" | tee "$OUT/sweep.log"
code=${PIPESTATUS[0]}
mkdir -p "$OUT/$NAME"
tar -C "$DIR" --exclude=checkpoint --exclude=tb -cf - . | tar -C "$OUT/$NAME" -xf -
echo "sweep exit status $code (3: stopped by the time budget; call again while the machine is warm)"
exit $code
