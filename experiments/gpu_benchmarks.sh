#!/usr/bin/env bash
# The GPU measurements, in parts; each part runs under its own time limit (seconds, from the
# environment) and each benchmark script rewrites its JSON as it goes, so a part stopped by its
# limit keeps what it measured. Everything written lands in OUT_DIR, packed into OUT_DIR.tgz at
# the end. docs/GPU.md describes the whole procedure.
#
# Usage, on the GPU host from the repository root:
#   bash experiments/gpu_benchmarks.sh OUT_DIR PART [PART ...]
# PARTs:
#   replay    bench_replay's full grid                         (REPLAY_S, default 120)
#   agent     bench_agent, every variant and batch size         (AGENT_S, 100)
#   warmup    compiles MJX-Warp's kernels of WARMUP_TASKS, one process per task at once, none holding
#             more GPU memory than it uses (WARMUP_S, 300; the kernels are cached in ~/.cache/warp)
#   envs      bench_envs: ENVS_TASKS at ENVS_BATCHES on ENVS_IMPLS (one process each; MJX-JAX at
#             ENVS_JAX_BATCHES), FetchPush presets ENVS_PRESETS at the last size, stage profile of
#             ENVS_PROFILE (MJX-JAX), the original on the host CPU (ENVS_ORIGINAL=1) (ENVS_S, 330)
#   stability experiments.stability: STABILITY_EPISODES random episodes per task (STABILITY_S, 300)
#   envsizes  bench_envs: FetchPush at 256 1024 16384           (ENVSIZES_S, 250)
#   stepprofile experiments.profile_step: where MJX-Warp's env step spends its time, scope by scope and kernel by
#             kernel, with its contacts and solver iterations, STEPPROFILE_TASKS at STEPPROFILE_BATCHES
#             (default FetchPush at 5120, the grid's worlds per call, and 65536)  (STEPPROFILE_S, 300)
#   fidelity  experiments.fidelity under FIDELITY_SET overrides (FIDELITY_S, 300)
#   train     bench_train (TRAIN_PARTS, TRAIN_ENVS, TRAIN_ARGS)  (TRAIN_S, 540)
#   profile   bench_train --parts profile at the grid's size (PROFILE_ENVS envs x PROFILE_SEEDS seeds, every
#             experiment on FetchPush, E0's physics on PROFILE_TASKS): OUT/bench_train_profile.json, the record
#             experiments.cost estimates GPU minutes from (PROFILE_S, 400)
#   cell      experiments.ablation CELL_ARGS (e.g. "--tasks FetchPush --exps E0", or "--budget 8": the owed pairs
#             that fit 8 minutes): train the selected pairs, play them on the original; results under OUT/ablation,
#             which starts as a copy of the committed experiments/results/ablation, so done pairs are skipped
#             (CELL_S, 560)
#   compile   experiments.compile_split: the evaluation rollout's share of the compile (COMPILE_S, 200)
#   curve     one E0 FetchPush run of CURVE_EPOCHS epochs, 5 seeds: its curves,
#             metrics and summary                               (CURVE_S, 300)
# Packages a host without internet access lacks come from .gpu/ (make gpu-bundle), unpacked on first use:
# site (mujoco, mujoco-mjx, brax, ... for Python 3.12) into GPU_SITE (default /tmp/site), ref (mujoco 3.11 +
# gymnasium-robotics 1.4.2, the original) into GPU_REF (default /tmp/ref, run as GPU_REF/python), and
# warp-lang 1.18.0 (warp-install.sh), each from its parts under .gpu/site/, .gpu/ref/ and .gpu/warp/: the
# parts of a run add up in GPU_PARTS (default /tmp/gpu-parts) with those of earlier runs on the host, and
# each package is installed once all its parts are there (experiments/gpu/parts.sh). Without
# .gpu/, the packages must be importable already (pip install -e '.[warp]'). A part that needs
# MJX-Warp stops with a message while warp-lang is not installed.
# OUT_DIR/timing.tsv: the seconds of each unpack and install step and of each part.
# PACK_TO=DIR: OUT_DIR.tgz is also copied into DIR every 15 s and at the end, so a job that a time
# limit ends early still leaves what it measured there.
# Caches of earlier runs on the same card and packages: .gpu/cache/caches-KEY.tgz (KEY names the card and the
# versions of jax, jaxlib, mujoco, mujoco-mjx and warp-lang) holds ~/.cache/warp (MJX-Warp's compiled kernels) and
# ~/.cache/phes_jax/xla (the XLA programs of phes_jax.run); it is unpacked before the parts, and at the end the
# caches are packed into PACK_TO (else OUT_DIR) as caches-KEY.tgz when that file stays under CACHE_MB (default 15)
# megabytes; CACHE_MB=0: neither. OUT_DIR/timing.tsv names the key and whether a cache was found.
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
# MJX-Warp allocates its CUDA graphs outside XLA's memory pool: with XLA's default preallocation (75% of
# the card) the 5-seed FetchPush cells failed on an H200 with "Warp CUDA error 2: out of memory" in
# wp_cuda_graph_create_exec. Half the card for XLA leaves Warp room (train state of a cell: about 1 GB).
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.5}
# seconds of each setup step and part, appended to OUT_DIR/timing.tsv (what a fresh host pays before its first figure)
since() { awk -v a="$1" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }'; }
stamp() { printf '%s\t%s\n' "$1" "$(since "$2")" >>"$out/timing.tsv"; }
t=$EPOCHREALTIME
site=${GPU_SITE:-/tmp/site}
ref=${GPU_REF:-/tmp/ref}
parts=${GPU_PARTS:-/tmp/gpu-parts}
# joined NAME: .gpu/NAME/'s parts (experiments/gpu/parts.sh) joined into $parts/NAME.tgz; status 0 once it is
# there, 3 while parts are missing (the next run, with the others copied over, adds them); a broken bundle stops
joined() {
  [ -f "$parts/$1.tgz" ] && return 0
  bash experiments/gpu/parts.sh join ".gpu/$1" "$parts/$1" "$parts/$1.tgz"
  local rc=$?
  [ "$rc" -ne 1 ] || exit 1
  return "$rc"
}
if [ -d .gpu/site ] && [ ! -d "$site/mujoco" ] && joined site; then
  mkdir -p "$site" && tar xzf "$parts/site.tgz" -C "$site" || exit 1
  stamp unpack-site "$t"
fi
export PYTHONPATH=$site:$PWD
warp_ready=0
t=$EPOCHREALTIME
if [ -d .gpu/warp ]; then
  bash .gpu/warp/warp-install.sh .gpu/warp "$site" && warp_ready=1
  stamp warp-install "$t"
elif python3 -c "import warp" 2>/dev/null; then
  warp_ready=1
fi
t=$EPOCHREALTIME
if [ -d .gpu/ref ] && [ ! -x "$ref/python" ] && joined ref; then
  mkdir -p "$ref/py" && tar xzf "$parts/ref.tgz" -C "$ref/py" || exit 1
  printf '#!/bin/sh\nPYTHONPATH=%s/py:%s exec python3 "$@"\n' "$ref" "$site" >"$ref/python" && chmod +x "$ref/python"
  stamp unpack-ref "$t"
fi
cache_mb=${CACHE_MB:-15}
key=$(python3 - <<'PY'
import importlib.metadata as md, re, subprocess
def version(name):
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return "none"
try:
    card = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True, text=True).stdout.splitlines()[0]
except (OSError, IndexError):
    card = "cpu"
try:
    import warp
    warp_version = warp.__version__
except ImportError:
    warp_version = "none"
names = [card, "jax" + version("jax"), "jaxlib" + version("jaxlib"), "mujoco" + version("mujoco"), "mjx" + version("mujoco-mjx"), "warp" + warp_version]
print(re.sub(r"[^A-Za-z0-9.]+", "-", "_".join(names)))
PY
)
caches=(warp phes_jax/xla)
t=$EPOCHREALTIME
if [ "$cache_mb" != 0 ] && [ -f ".gpu/cache/caches-$key.tgz" ]; then
  mkdir -p ~/.cache && tar xzf ".gpu/cache/caches-$key.tgz" -C ~/.cache && stamp "unpack-cache caches-$key.tgz" "$t"
else
  stamp "no-cache caches-$key.tgz" "$t"
fi
save_caches() {
  [ "$cache_mb" != 0 ] || return 0
  local present=() c dest="${PACK_TO:-$out}/caches-$key.tgz"
  for c in "${caches[@]}"; do [ -d ~/.cache/"$c" ] && present+=("$c"); done
  [ ${#present[@]} -gt 0 ] || return 0
  tar czf "$dest.part" -C ~/.cache "${present[@]}" || return 0
  if [ "$(du -m "$dest.part" | cut -f1)" -lt "$cache_mb" ]; then
    mv "$dest.part" "$dest" && printf 'cache-saved\t%s MB\n' "$(du -m "$dest" | cut -f1)" >>"$out/timing.tsv"
  else
    printf 'cache-too-large\t%s MB\n' "$(du -m "$dest.part" | cut -f1)" >>"$out/timing.tsv" && rm -f "$dest.part"
  fi
}
original=()
if [ -n "${ENVS_ORIGINAL:-}" ] && [ -x "$ref/python" ]; then
  original=(--original-python "$ref/python" --original-seconds 3 --original-tasks FetchReach FetchPush FetchSlide FetchPickAndPlace)
fi
needs_warp() {
  [ "$warp_ready" = 1 ] || { echo "part $1 needs MJX-Warp: warp-lang is not installed (copy every .gpu/warp part, or pip install warp-lang)"; return 1; }
}
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader | tee "$out/gpu.txt"
quiet() { grep -v "import warp\|mujoco_warp"; }
for part in "$@"; do
  echo "== $part $(date +%T)"
  t=$EPOCHREALTIME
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
    stepprofile) needs_warp stepprofile && timeout "${STEPPROFILE_S:-300}" python3 -m experiments.profile_step \
      --out "$out" --tasks ${STEPPROFILE_TASKS:-FetchPush} --batches ${STEPPROFILE_BATCHES:-5120 65536} ;;
    fidelity) timeout "${FIDELITY_S:-300}" python3 -m experiments.fidelity --out "$out/fidelity" --set ${FIDELITY_SET:-} ;;
    train) timeout "${TRAIN_S:-540}" python3 -m experiments.bench_train --out "$out" --parts "${TRAIN_PARTS:-sps,seeds,to90}" \
      --envs "${TRAIN_ENVS:-256,1024,4096}" ${TRAIN_ARGS:-} ;;
    profile) timeout "${PROFILE_S:-400}" python3 -m experiments.bench_train --out "$out" --tag _profile --parts profile \
      --envs "${PROFILE_ENVS:-256}" --profile-seeds "${PROFILE_SEEDS:-5}" --exps "${PROFILE_EXPS:-E0,E1,E2,E3}" \
      --sps-cycles "${PROFILE_CYCLES:-2}" --repeats 2 \
      --profile-tasks "${PROFILE_TASKS:-FetchPickAndPlace,FetchSlide}" ;;
    cell) mkdir -p "$out/ablation" && cp -r experiments/results/ablation/. "$out/ablation/" \
      && timeout "${CELL_S:-560}" python3 -m experiments.ablation ${CELL_ARGS:-} --original-python "$ref/python" \
      --runs-dir /tmp/ablation-runs --results-dir "$out/ablation" ;;
    compile) timeout "${COMPILE_S:-200}" python3 -m experiments.compile_split --out "$out" ;;
    curve) timeout "${CURVE_S:-300}" python3 -m phes_jax.run --exp E0 --env FetchPush --epochs "${CURVE_EPOCHS:-10}" \
      --out /tmp/curve ${CURVE_ARGS:-} && mkdir -p "$out/curve" \
      && cp /tmp/curve/*.png /tmp/curve/*.json /tmp/curve/*.csv /tmp/curve/*.jsonl "$out/curve/" 2>/dev/null ;;
    *) echo "unknown part $part" ;;
  esac 2>&1 | quiet
  stamp "part-$part" "$t"
done
[ -z "$packer" ] || kill "$packer"
save_caches
pack
# the parts' own last lines (a cell's "ran:" / "still owed" summary) stay the last lines of the output
(cd "$out" && find . -type f ! -name files.txt | sort > files.txt)
echo "== $(wc -l < "$out/files.txt") files in $out, listed in $out/files.txt"
