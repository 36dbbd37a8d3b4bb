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
#   envs      bench_envs: ENVS_TASKS at ENVS_BATCHES, FetchPush presets ENVS_PRESETS at the
#             last size, stage profile of ENVS_PROFILE, the original on the host CPU (ENVS_S, 330)
#   envsizes  bench_envs: FetchPush at 256 1024 16384           (ENVSIZES_S, 250)
#   fidelity  experiments.fidelity under FIDELITY_SET overrides (FIDELITY_S, 300)
#   train     bench_train (TRAIN_PARTS, TRAIN_ENVS, TRAIN_ARGS)  (TRAIN_S, 540)
#   compile   experiments.compile_split: the evaluation rollout's share of the compile (COMPILE_S, 200)
#   curve     one E0 FetchPush run of CURVE_EPOCHS epochs, 5 seeds: its curves,
#             metrics and summary                               (CURVE_S, 300)
# Packages the GPU image lacks travel in .gpu/ (make gpu-bundle; carry .gpu):
# site.tgz (mujoco, mujoco-mjx, brax, ... for Python 3.12) and ref.tgz
# (mujoco 3.11 + gymnasium-robotics 1.4.2, the original, run as /tmp/ref/python).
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
if [ -f .gpu/site.tgz ]; then
  mkdir -p /tmp/site && tar xzf .gpu/site.tgz -C /tmp/site || exit 1
  export PYTHONPATH=/tmp/site:$PWD
fi
original=()
if [ -f .gpu/ref.tgz ]; then
  mkdir -p /tmp/ref/py && tar xzf .gpu/ref.tgz -C /tmp/ref/py || exit 1
  printf '#!/bin/sh\nPYTHONPATH=/tmp/ref/py:/tmp/site exec python3 "$@"\n' >/tmp/ref/python && chmod +x /tmp/ref/python
  original=(--original-python /tmp/ref/python --original-seconds 3 --original-tasks FetchReach FetchPush FetchSlide FetchPickAndPlace)
fi
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader | tee "$out/gpu.txt"
quiet() { grep -v "import warp\|mujoco_warp"; }
for part in "$@"; do
  echo "== $part $(date +%T)"
  case $part in
    replay) timeout "${REPLAY_S:-120}" python3 -m experiments.bench_replay --out "$out" ;;
    agent) timeout "${AGENT_S:-100}" python3 -m experiments.bench_agent --out "$out" ;;
    envs) timeout "${ENVS_S:-330}" python3 -m experiments.bench_envs --out "$out" --tasks ${ENVS_TASKS:-FetchReach FetchPush FetchSlide FetchPickAndPlace} --batches ${ENVS_BATCHES:-4096} \
      --steps 10 --presets ${ENVS_PRESETS-iter4} --profile ${ENVS_PROFILE-} "${original[@]}" ;;
    envsizes) timeout "${ENVSIZES_S:-250}" python3 -m experiments.bench_envs --out "$out/sizes" --tasks FetchPush \
      --batches 256 1024 16384 --steps 10 --presets ;;
    fidelity) timeout "${FIDELITY_S:-300}" python3 -m experiments.fidelity --out "$out/fidelity" --set ${FIDELITY_SET:-} ;;
    train) timeout "${TRAIN_S:-540}" python3 -m experiments.bench_train --out "$out" --parts "${TRAIN_PARTS:-sps,seeds,to90}" \
      --envs "${TRAIN_ENVS:-256,1024,4096}" ${TRAIN_ARGS:-} ;;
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
