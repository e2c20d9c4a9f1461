#!/usr/bin/env bash
# One call of a results program on a GPU machine (docs/results.md):
#
#   bash experiments/gpu_results.sh OUT_DIR PROGRAM [BUNDLE_DIR]
#
# OUT_DIR: a folder for what comes back (call.log, gpu.txt, PROGRAM's small outputs as results.tgz: CSVs, config, tables,
# figures, policies; never checkpoints; the tar holds one folder named as PROGRAM's last part, which is
# experiments/results/PROGRAM; compile_cache.tgz, JAX's compilation cache, where it packs into 15 MiB: its size is
# logged either way). PROGRAM: a name of `python -m experiments.programs list` (table/lift, ...).
# BUNDLE_DIR: a bundle of tools/offline_bundle.py for a machine without the project's packages.
# Environment: MINUTES (this whole call, default 9), START_MINUTES (start the program after the smoke only with
# this many minutes of the call left, default 3: its first chunk always runs, so one begun with less would run past
# the call's limit unsaved), WORK (runs and checkpoints on that machine, default
# /tmp/dspear-work), SITE (where a bundle is installed, default /tmp/dspear-site), DRY_RUN=1 (check the program's
# flags and print the commands, run nothing), EVALUATE=1 (once the program has finished: evaluate its policies
# in robosuite itself on the machine's CPU cores, the table's robosuite column), SKIP_SMOKE=1 (no smoke: for a program
# whose code has passed its smoke on this kind of card; its first chunk then compiles), JOB_MINUTES (see below).
#
# JOB_MINUTES=M: the call's work runs as a job detached from the call (its own process session), which the machine
# keeps running between calls: the first call starts it with M minutes for all of it; this call and every later one
# on the same machine follow it for MINUTES and bring back its outputs so far (OUT_DIR/job.log, results.tgz, a
# partial run's CSVs too). No restart, checkpoint restore or reload of compiled computations between calls. Exit status 3 while the
# job runs (call again at once), then the job's own; a finished job is reported again, not rerun.
#
# The first call on a machine installs, checks the imports, runs the program's smoke (the same program for two
# chunks: it compiles what the full run compiles, into the persistent cache; a failure stops the call here with a
# clear message), then starts the program, stopped by its time budget. A later call on the same warm machine
# resumes it. Exit status: 0 finished, 3 stopped by the budget (call again at once, the machine idles out in
# ~30 s), 2 bad arguments, 1 failed.
set -uo pipefail
OUT_DIR=${1:?usage: bash experiments/gpu_results.sh OUT_DIR PROGRAM [BUNDLE_DIR]}
PROGRAM=${2:?usage: bash experiments/gpu_results.sh OUT_DIR PROGRAM [BUNDLE_DIR]}
BUNDLE=${3:-}
MINUTES=${MINUTES:-9} START_MINUTES=${START_MINUTES:-3} WORK=${WORK:-/tmp/dspear-work} SITE=${SITE:-/tmp/dspear-site}
started=$(date +%s)
mkdir -p "$OUT_DIR" || exit 1
exec > >(tee -a "$OUT_DIR/call.log") 2>&1
if [ -n "$BUNDLE" ]; then
  source tools/offline_env.sh "$BUNDLE" "$SITE" || { echo "error: installing $BUNDLE failed"; exit 1; }
fi
python3 -m experiments.programs check "$PROGRAM" || exit 2
read -r -a FLAGS <<<"$(python3 -m experiments.programs argv "$PROGRAM")"
read -r -a SMOKE_FLAGS <<<"$(python3 -m experiments.programs argv "$PROGRAM" --smoke)"
for i in "${!FLAGS[@]}"; do [ "${FLAGS[$i]}" = --envs ] && TASK=${FLAGS[$((i + 1))],,}; done  # a program is one task
GROUP=$WORK/$PROGRAM  # the program's folder: experiments.sweep writes the run into GROUP/<task>
RUN=$GROUP/$TASK
SMOKE=$WORK/smoke/$PROGRAM
# Minutes of this call left, less $1; never 0, which as a --time-budget means no limit.
minutes_left() { python3 -c "print(max(0.01, round($MINUTES - ($(date +%s) - $started) / 60 - ${1:-0}, 2)))"; }
# JAX's persistent compilation cache on that machine (dspear_jax/compile_cache.py's folder unless one is chosen)
CACHE=${JAX_COMPILATION_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/dspear_jax/xla}
cache_back() {  # the cache's size in the log, and the cache itself where it is small enough to come back (15 MiB)
  [ -d "$CACHE" ] || return 0
  local mib; mib=$(du -sm "$CACHE" | cut -f1)
  echo "compile cache: $mib MiB, $(find "$CACHE" -type f | wc -l) files ($CACHE)"
  [ "$mib" -le 60 ] || return 0  # compiled code packs ~2x at best: no tar of a cache that cannot come back
  tar -C "$CACHE" -czf "$OUT_DIR/compile_cache.tgz" . 2>/dev/null
  [ "$(du -m "$OUT_DIR/compile_cache.tgz" | cut -f1)" -le 15 ] || rm -f "$OUT_DIR/compile_cache.tgz"
}
bring_back() {  # the program's small outputs into OUT_DIR (at most a few MB)
  # its one folder is named as the program's last part (lift, lift-dspear): experiments/results/PROGRAM
  [ -d "$RUN" ] && tar -C "$GROUP" --exclude=checkpoint --exclude=tb --transform "s,^$TASK,$(basename "$PROGRAM")," \
    -czf "$OUT_DIR/results.tgz" "$TASK"
}
if [ -n "${JOB_MINUTES:-}" ] && [ "${DRY_RUN:-0}" != 1 ]; then
  JOB=$WORK/job/$(echo "$PROGRAM" | tr / -)
  if [ ! -f "$JOB/pid" ]; then
    rm -rf "$JOB" && mkdir -p "$JOB" || exit 1
    echo "job: $PROGRAM detached, $JOB_MINUTES minutes for all of it"
    # setsid: its own session, so the job outlives this call; its exit status lands in $JOB/rc. (MINUTES is
    # assigned before JOB_MINUTES is emptied: a command's assignments expand left to right.)
    MINUTES=$JOB_MINUTES DRAIN=${DRAIN:-1} JOB_MINUTES='' setsid \
      bash -c 'bash experiments/gpu_results.sh "$1" "$2" "$3"; echo $? > "$4"' \
      _ "$JOB/out" "$PROGRAM" "$BUNDLE" "$JOB/rc" </dev/null >/dev/null 2>&1 &
    echo $! > "$JOB/pid"
  else
    echo "job: following $PROGRAM (pid $(cat "$JOB/pid"))"
  fi
  while [ ! -f "$JOB/rc" ] && kill -0 "$(cat "$JOB/pid")" 2>/dev/null \
        && python3 -c "import sys; sys.exit($(minutes_left) <= 0.4)"; do sleep 5; done
  sleep 1  # a job that just ended writes its rc
  cp "$JOB/out/call.log" "$OUT_DIR/job.log" 2>/dev/null
  for f in gpu.txt smoke.tgz compile_cache.tgz; do [ -f "$JOB/out/$f" ] && cp "$JOB/out/$f" "$OUT_DIR/"; done
  bring_back
  if [ -f "$JOB/rc" ]; then
    echo "gpu_results $PROGRAM: job finished, exit status $(cat "$JOB/rc") (job.log)"
    exit "$(cat "$JOB/rc")"
  fi
  if ! kill -0 "$(cat "$JOB/pid")" 2>/dev/null; then
    echo "error: the job of $PROGRAM ended without an exit status (killed?); job.log has its last lines"
    exit 1
  fi
  echo "gpu_results $PROGRAM: job still running after $(( $(date +%s) - started )) s; exit status 3 (call again at once)"
  exit 3
fi
if [ "${DRY_RUN:-0}" = 1 ]; then
  echo "smoke: python3 -m experiments.sweep ${SMOKE_FLAGS[*]} --out $SMOKE"
  echo "run:   python3 -m experiments.sweep ${FLAGS[*]} --out $GROUP --time-budget M [--drain-on-stop] [--resume]"
  echo "evaluate: python3 -m experiments.evaluate $RUN --backend robosuite"
  exit 0
fi
if command -v nvidia-smi >/dev/null; then nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT_DIR/gpu.txt"; fi
python3 -c "import jax, mujoco, mujoco.mjx, robosuite, orbax.checkpoint, matplotlib, h5py, tqdm, tensorboardX, tyro
print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" 2>&1 | grep -v -e "Failed to import" || exit 1
quiet() { grep --line-buffered -v -e "robosuite INFO" -e "robosuite WARNING" -e "robosuite_logs" -e "Failed to import" \
  -e "RuntimeWarning" -e "c_arg = "; }
# DRAIN=1 (a job, unless DRAIN=0: its stop is the machine's end): the budget's stop finishes the evaluations in
# flight, so every chunk run is logged; the program's budget holds that drain, and the drained checkpoint and the
# reports after it take the second minute kept here.
if [ "${DRAIN:-0}" = 1 ]; then STOP=(--drain-on-stop) RESERVE=2; else STOP=() RESERVE=1; fi
code=0
PASSED=$WORK/smoke/$(echo "$PROGRAM" | tr / -).passed  # this machine ran the program's smoke (or skipped it)
if [ -f "$PASSED" ] && [ -f "$RUN/config.json" ]; then  # started here: resume (from step 0 if never checkpointed)
  python3 -m experiments.sweep "${FLAGS[@]}" --out "$GROUP" --time-budget "$(minutes_left $RESERVE)" "${STOP[@]}" \
    --resume 2>&1 | quiet
  code=${PIPESTATUS[0]}
else
  if [ "${SKIP_SMOKE:-0}" = 1 ] && [ ! -f "$PASSED" ]; then
    echo "no smoke (SKIP_SMOKE=1): the program's first chunk compiles"
    mkdir -p "$(dirname "$PASSED")" && touch "$PASSED"
  elif [ ! -f "$PASSED" ]; then
    rm -rf "$SMOKE"
    echo "smoke: $PROGRAM for 2 chunks (compiles the full program)"
    python3 -m experiments.sweep "${SMOKE_FLAGS[@]}" --out "$SMOKE" 2>&1 | quiet
    smoke_code=${PIPESTATUS[0]}
    tar -C "$SMOKE" --exclude=checkpoint --exclude=tb -czf "$OUT_DIR/smoke.tgz" . 2>/dev/null
    if [ "$smoke_code" != 0 ]; then
      echo "error: the smoke of $PROGRAM failed (above, exit status $smoke_code); nothing was started"
      exit 1
    fi
    rm -rf "$SMOKE" && mkdir -p "$(dirname "$PASSED")" && touch "$PASSED"
    echo "smoke passed after $(( $(date +%s) - started )) s"
    if python3 -c "import sys; sys.exit($(minutes_left) >= $START_MINUTES)"; then
      echo "gpu_results $PROGRAM: $(minutes_left) minutes left, under START_MINUTES=$START_MINUTES: not started;" \
           "exit status 3 after $(( $(date +%s) - started )) s (call again at once to start it)"
      exit 3
    fi
  fi
  rm -rf "$GROUP"  # not started on this machine (the smoke had not passed here): nothing of it to keep
  echo "starting $PROGRAM"
  python3 -m experiments.sweep "${FLAGS[@]}" --out "$GROUP" --time-budget "$(minutes_left $RESERVE)" "${STOP[@]}" \
    2>&1 | quiet
  code=${PIPESTATUS[0]}
fi
bring_back
if [ "$code" = 0 ] && [ "${EVALUATE:-0}" = 1 ]; then
  python3 -m experiments.evaluate "$RUN" --backend robosuite 2>&1 | quiet
  code=${PIPESTATUS[0]}
  bring_back
fi
cache_back
echo "gpu_results $PROGRAM: exit status $code after $(( $(date +%s) - started )) s (3: stopped by its budget, call again)"
exit "$code"
