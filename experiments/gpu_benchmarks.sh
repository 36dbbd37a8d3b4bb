#!/usr/bin/env bash
# The GPU measurements, in parts that each fit one device command (10 minutes).
# Each part runs under its own time limit (seconds, from the environment) and
# each benchmark script rewrites its JSON as it goes, so a limit hit keeps what
# was measured. Everything written lands in OUT_DIR, packed into OUT_DIR.tgz
# at the end (the device tool returns at most 8 files).
#
# Usage, on the GPU machine from the repo root:
#   experiments/gpu_benchmarks.sh OUT_DIR PART [PART ...]
# PARTs:
#   replay    bench_replay's full grid                         (REPLAY_S, default 120)
#   agent     bench_agent, every variant and batch size         (AGENT_S, 100)
#   warmup    compiles MJX-Warp's kernels of WARMUP_TASKS, one process per task at once, none holding
#             more GPU memory than it uses (WARMUP_S, 300; the kernels are cached in ~/.cache/warp for as
#             long as the machine lives)
#   envs      bench_envs: ENVS_TASKS at ENVS_BATCHES on ENVS_IMPLS (one process each; MJX-JAX at
#             ENVS_JAX_BATCHES), FetchPush presets ENVS_PRESETS at the last size, stage profile of
#             ENVS_PROFILE (MJX-JAX), the original on the host CPU (ENVS_ORIGINAL=1) (ENVS_S, 330)
#   stability experiments.stability: STABILITY_EPISODES random episodes per task (STABILITY_S, 300)
#   envsizes  bench_envs: FetchPush at 256 1024 16384           (ENVSIZES_S, 250)
#   fidelity  experiments.fidelity under FIDELITY_SET overrides (FIDELITY_S, 300)
#   train     bench_train (TRAIN_PARTS, TRAIN_ENVS, TRAIN_ARGS)  (TRAIN_S, 540)
#   profile   bench_train --parts profile at the grid's size (PROFILE_ENVS envs x PROFILE_SEEDS seeds, every
#             experiment on FetchPush, E0's physics on PROFILE_TASKS): OUT/bench_train_profile.json, the record
#             experiments.cost estimates GPU minutes from (PROFILE_S, 400)
#   cell      experiments.ablation CELL_ARGS (e.g. "--tasks FetchPush --exps E0"): train the selected pairs,
#             play them on the original (/tmp/ref/python), results under OUT/ablation (CELL_S, 560)
#   compile   experiments.compile_split: the evaluation rollout's share of the compile (COMPILE_S, 200)
#   curve     one E0 FetchPush run of CURVE_EPOCHS epochs, 5 seeds: its curves,
#             metrics and summary                               (CURVE_S, 300)
# Packages the GPU image lacks travel in .gpu/ (make gpu-bundle): site.tgz (mujoco, mujoco-mjx,
# brax, ... for Python 3.12), ref.tgz (mujoco 3.11 + gymnasium-robotics 1.4.2, the original, run
# as /tmp/ref/python) and warp/ (warp-lang 1.18.0 in three parts of 28 MB: a command's files are
# at most 64 MiB). The device machine keeps /tmp while it stays warm (30 s after a call), so:
#   call 1: carry .gpu/site.tgz .gpu/ref.tgz .gpu/warp/p00 (+ NPARTS SHA256 warp-install.sh)
#           and run the parts that need no warp (MJX-JAX: ENVS_IMPLS=jax)
#   call 2: carry .gpu/warp/p01 (+ the three files); any part, or none
#   call 3: carry .gpu/warp/p02 (+ the three files): warp-lang installs, every part runs
# A part that needs MJX-Warp before all parts have arrived stops with a message.
# PACK_TO=DIR (the device's $OUT): OUT_DIR.tgz is also copied there every 15 s
# and at the end, so a call cut short by a time limit still returns what it measured.
set -u
out=$1; shift
mkdir -p "$out"
pack() {
  tar czf "$out.tgz.part" -C "$out" . && mv "$out.tgz.part" "$out.tgz" && { [ -z "${PACK_TO:-}" ] || cp "$out.tgz" "$PACK_TO/"; }
}
packer=
if [ -n "${PACK_TO:-}" ]; then
  (while sleep 15; do pack; done) &
  packer=$!
fi
export PYTHONUNBUFFERED=1
if [ -f .gpu/site.tgz ] && [ ! -d /tmp/site/mujoco ]; then
  mkdir -p /tmp/site && tar xzf .gpu/site.tgz -C /tmp/site || exit 1
fi
export PYTHONPATH=/tmp/site:$PWD
warp_ready=0
if [ -d .gpu/warp ]; then
  bash .gpu/warp/warp-install.sh .gpu/warp /tmp/site && warp_ready=1
fi
if [ -f .gpu/ref.tgz ] && [ ! -x /tmp/ref/python ]; then
  mkdir -p /tmp/ref/py && tar xzf .gpu/ref.tgz -C /tmp/ref/py || exit 1
  printf '#!/bin/sh\nPYTHONPATH=/tmp/ref/py:/tmp/site exec python3 "$@"\n' >/tmp/ref/python && chmod +x /tmp/ref/python
fi
original=()
if [ -n "${ENVS_ORIGINAL:-}" ] && [ -x /tmp/ref/python ]; then
  original=(--original-python /tmp/ref/python --original-seconds 3 --original-tasks FetchReach FetchPush FetchSlide FetchPickAndPlace)
fi
needs_warp() {
  [ "$warp_ready" = 1 ] || { echo "part $1 needs MJX-Warp: warp-lang is not installed yet (send the remaining .gpu/warp parts)"; return 1; }
}
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader | tee "$out/gpu.txt"
quiet() { grep -v "import warp\|mujoco_warp"; }
for part in "$@"; do
  echo "== $part $(date +%T)"
  case $part in
    replay) timeout "${REPLAY_S:-120}" python3 -m experiments.bench_replay --out "$out" ;;
    agent) timeout "${AGENT_S:-100}" python3 -m experiments.bench_agent --out "$out" ;;
    warmup) needs_warp warmup && for t in ${WARMUP_TASKS:-FetchReach FetchPush FetchSlide FetchPickAndPlace}; do
        XLA_PYTHON_CLIENT_PREALLOCATE=false timeout "${WARMUP_S:-300}" python3 -m experiments.stability --out "/tmp/warmup/$t" --tasks "$t" --episodes 4 --batch 4 \
          >"/tmp/warmup-$t.log" 2>&1 & done; wait; tail -n 2 /tmp/warmup-*.log ;;
    envs) { [[ "${ENVS_IMPLS:-warp jax}" != *warp* ]] || needs_warp envs; } && timeout "${ENVS_S:-330}" \
      python3 -m experiments.bench_envs --out "$out/envs" --impls ${ENVS_IMPLS:-warp jax} \
      --tasks ${ENVS_TASKS:-FetchReach FetchPush FetchSlide FetchPickAndPlace} --batches ${ENVS_BATCHES:-4096} \
      ${ENVS_JAX_BATCHES:+--jax-batches $ENVS_JAX_BATCHES} --steps 10 --presets ${ENVS_PRESETS-} --profile ${ENVS_PROFILE-} "${original[@]}" ;;
    stability) needs_warp stability && timeout "${STABILITY_S:-300}" python3 -m experiments.stability --out "$out" \
      --episodes "${STABILITY_EPISODES:-262144}" --batch "${STABILITY_BATCH:-65536}" ;;
    envsizes) timeout "${ENVSIZES_S:-250}" python3 -m experiments.bench_envs --out "$out/sizes" --tasks FetchPush \
      --batches 256 1024 16384 --steps 10 --presets ;;
    fidelity) timeout "${FIDELITY_S:-300}" python3 -m experiments.fidelity --out "$out/fidelity" --set ${FIDELITY_SET:-} ;;
    train) timeout "${TRAIN_S:-540}" python3 -m experiments.bench_train --out "$out" --parts "${TRAIN_PARTS:-sps,seeds,to90}" \
      --envs "${TRAIN_ENVS:-256,1024,4096}" ${TRAIN_ARGS:-} ;;
    profile) timeout "${PROFILE_S:-400}" python3 -m experiments.bench_train --out "$out" --tag _profile --parts profile \
      --envs "${PROFILE_ENVS:-256}" --profile-seeds "${PROFILE_SEEDS:-5}" --exps "${PROFILE_EXPS:-E0,E1,E2,E3}" \
      --sps-cycles "${PROFILE_CYCLES:-2}" --repeats 2 \
      --profile-tasks "${PROFILE_TASKS:-FetchPickAndPlace,FetchSlide}" ;;
    cell) timeout "${CELL_S:-560}" python3 -m experiments.ablation ${CELL_ARGS:-} --original-python /tmp/ref/python \
      --runs-dir /tmp/ablation-runs --results-dir "$out/ablation" ;;
    compile) timeout "${COMPILE_S:-200}" python3 -m experiments.compile_split --out "$out" ;;
    curve) timeout "${CURVE_S:-300}" python3 -m phes_jax.run --exp E0 --env FetchPush --epochs "${CURVE_EPOCHS:-10}" \
      --out /tmp/curve ${CURVE_ARGS:-} && mkdir -p "$out/curve" \
      && cp /tmp/curve/*.png /tmp/curve/*.json /tmp/curve/*.csv /tmp/curve/*.jsonl "$out/curve/" 2>/dev/null ;;
    *) echo "unknown part $part" ;;
  esac 2>&1 | quiet
done
[ -z "$packer" ] || kill "$packer"
pack
ls -laR "$out"
