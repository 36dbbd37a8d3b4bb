# phes_jax: install / test / run / bench / reference / ablation / docs
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
REF_VENV ?= .venv-ref

.PHONY: install test test-fidelity test-quick run run-push run-push-e0 run-pnp run-pnp-e0 evaluate bench reference reference-venv peers-venv peers scripted-transfer fidelity ablation ablation-report docs gpu-bundle

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install -q -e ".[test,warp]"

# test files run in TEST_WORKERS processes (pytest-xdist), each file whole in one of them, so the envs
# tests/conftest.py compiles once per process and each file's module fixtures are built once
TEST_WORKERS ?= 2

# the side environment too: tests/test_evaluate.py plays the original envs in it
test: install reference-venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-fidelity: install
	$(BIN)/python -m pytest -q -m mjx_replay tests/test_fetch_env.py

test-quick: install reference-venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow and not mjx_replay"

# FetchReach with the physics env.impl=auto picks: without a GPU, MuJoCo's C engine and the small CPU default
# (experiments/presets/cpu.json; its wall clock: docs/BENCHMARKS.md); on a CUDA GPU, MJX-Warp and the full preset.
run: install
	$(BIN)/python -m phes_jax.run --exp E0 --env FetchReach --out runs/E0-FetchReach-$$(date +%Y%m%d-%H%M%S)

# FetchPush with PHES (E1) until the mean of its last 5 evaluations is at 90% eval success (phes_jax.run
# --until-success --sustain 5; at most the preset's epochs); without a GPU at E1's CPU schedule
# (experiments/presets/cpu.json, then cpu_FetchPush.json, then cpu_FetchPush_E1.json; docs/TRAINING.md), on a GPU at
# the preset's. run-push-e0: the baseline, E0, at cpu.json then cpu_FetchPush.json, to its default --sustain 3.
run-push: install
	$(BIN)/python -m phes_jax.run --exp E1 --env FetchPush --until-success 0.9 --sustain 5 --out runs/E1-FetchPush-$$(date +%Y%m%d-%H%M%S)

run-push-e0: install
	$(BIN)/python -m phes_jax.run --exp E0 --env FetchPush --until-success 0.9 --out runs/E0-FetchPush-$$(date +%Y%m%d-%H%M%S)

# FetchPickAndPlace the same way (without a GPU: cpu.json, then cpu_FetchPickAndPlace.json, E0's and E1's schedule:
# the one point measured for E1 is E0's). run-pnp-e0: the baseline, E0, to its default --sustain 3.
run-pnp: install
	$(BIN)/python -m phes_jax.run --exp E1 --env FetchPickAndPlace --until-success 0.9 --sustain 5 --out runs/E1-FetchPickAndPlace-$$(date +%Y%m%d-%H%M%S)

run-pnp-e0: install
	$(BIN)/python -m phes_jax.run --exp E0 --env FetchPickAndPlace --until-success 0.9 --out runs/E0-FetchPickAndPlace-$$(date +%Y%m%d-%H%M%S)

# A run's policies on its MJX env and on the original gymnasium-robotics envs: make evaluate RUN=runs/NAME
evaluate: install reference-venv
	@test -n "$(RUN)" || { echo "make evaluate RUN=runs/NAME (a phes_jax.run run folder)"; exit 2; }
	$(BIN)/python -m phes_jax.evaluate $(RUN) --original-python $(REF_VENV)/bin/python $(EVALUATE_ARGS)

# Side environment with the original gymnasium-robotics 1.4.2 (needs mujoco <= 3.11).
$(REF_VENV)/bin/python:
	$(PY) -m venv $(REF_VENV)
	$(REF_VENV)/bin/pip install -q --upgrade pip
	$(REF_VENV)/bin/pip install -q mujoco==3.11.0 gymnasium==1.4.0 gymnasium-robotics==1.4.2

reference-venv: $(REF_VENV)/bin/python

# The peers' side environment: the original envs (as .venv-ref) with PyTorch (CPU) and Stable-Baselines3.
PEERS_VENV ?= .venv-peers
$(PEERS_VENV)/bin/python:
	$(PY) -m venv $(PEERS_VENV)
	$(PEERS_VENV)/bin/pip install -q --upgrade pip
	$(PEERS_VENV)/bin/pip install -q mujoco==3.11.0 gymnasium==1.4.0 gymnasium-robotics==1.4.2 torch==2.13.0 \
		stable-baselines3==2.9.2 sb3-contrib==2.9.0

peers-venv: $(PEERS_VENV)/bin/python

# Stable-Baselines3 on the original tasks, one job at a time (docs/BENCHMARKS.md): PEER_RUNS algo:env, PEER_SEEDS.
PEER_RUNS ?= ddpg:FetchReach-v4 ddpg:FetchPush-v4 tqc:FetchPush-v4
PEER_SEEDS ?= 0 1 2
PEER_SECONDS ?= 600
peers: peers-venv
	for run in $(PEER_RUNS); do for seed in $(PEER_SEEDS); do \
		$(PEERS_VENV)/bin/python experiments/peers/sb3_her.py --algo $${run%%:*} --env $${run#*:} --seed $$seed \
			--max-seconds $(PEER_SECONDS) --out experiments/results/peers/sb3_$${run%%:*}_$${run#*:}_seed$${seed}_cpu.json \
			|| exit 1; done; done

# Scripted push, grasp and strike episodes from the original's starts on a physics, against the original
# (docs/FIDELITY.md, "Scripted controllers"); SCRIPTED_IMPL=c or warp (warp: 15-20 min on 2 cores).
SCRIPTED_IMPL ?= c
scripted-transfer: install
	$(BIN)/python -m experiments.scripted_transfer --out experiments/results --impl $(SCRIPTED_IMPL)

reference: reference-venv install
	$(REF_VENV)/bin/python experiments/reference/generate.py --out-dir tests/data
	$(BIN)/python -m pytest -q tests/test_reference_data.py

fidelity: install
	$(BIN)/python -m experiments.fidelity --out experiments/results

bench: install reference-venv
	$(BIN)/python -m experiments.bench_envs --out experiments/results --original-python $(REF_VENV)/bin/python
	$(BIN)/python -m experiments.bench_replay --out experiments/results
	$(BIN)/python -m experiments.bench_agent --out experiments/results
	$(BIN)/python -m experiments.bench_train --out experiments/results
	$(BIN)/python -m experiments.bench_render --out experiments/results --original-python $(REF_VENV)/bin/python

# The E0-E3 ablation grid (experiments/ablation.json; pairs with committed results are skipped).
# Pass a selection with ABLATION_ARGS, e.g. make ablation ABLATION_ARGS="--tasks FetchPush --exps E0,E2"
ablation: install
	$(BIN)/python -m experiments.ablation $(ABLATION_ARGS)
	$(MAKE) docs

ablation-report: docs

# One frame of phes_jax.render per task in the original's scene (the default style and camera), from a committed
# policy: FetchPush, the E0 policy of the CPU study's generalization control, 8 episodes from seed 0, frame 219 =
# episode 4 at step 15, the block pushed towards the goal; FetchPickAndPlace, the CPU study's E0 seed 1, 2 episodes
# from seed 0, frame 35 = episode 0 at step 35, the block held up at the goal. Rebuilt when the policy or the
# drawing code changes.
PUSH_RUN := experiments/results/ablation_cpu/FetchPush/gen-E0/seed0
PNP_RUN := experiments/results/ablation_cpu/FetchPickAndPlace/E0/seed1
RENDER_FIGURES := docs/render_FetchPush.png docs/render_FetchPickAndPlace.png
docs/render_FetchPush.png: RENDER_RUN := $(PUSH_RUN)
docs/render_FetchPush.png: RENDER_ARGS := --episodes 8 --seed 0 --frame 219
docs/render_FetchPush.png: $(PUSH_RUN)/policy.msgpack $(PUSH_RUN)/config.json
docs/render_FetchPickAndPlace.png: RENDER_RUN := $(PNP_RUN)
docs/render_FetchPickAndPlace.png: RENDER_ARGS := --episodes 2 --seed 0 --frame 35
docs/render_FetchPickAndPlace.png: $(PNP_RUN)/policy.msgpack $(PNP_RUN)/config.json
$(RENDER_FIGURES): phes_jax/render.py envs/fetch/visual.py | install reference-venv
	$(BIN)/python -m phes_jax.render $(RENDER_RUN) --out $@ $(RENDER_ARGS) --original-python $(REF_VENV)/bin/python

# The ablation's REPORT.md, then every generated table of README.md and docs/, from experiments/results/
# (tests/test_docs.py fails while one is out of date), and the rendered frames of README.md and docs/TRAINING.md.
docs: install $(RENDER_FIGURES)
	$(BIN)/python -m experiments.report
	$(BIN)/python -m experiments.screen
	$(BIN)/python -m experiments.docs

# For a GPU host without internet access (docs/GPU.md): what a Python 3.12 image with jax, flax, optax,
# chex, orbax, numpy, scipy and matplotlib lacks, packed into .gpu/: site/ (this project's physics
# packages, a tgz in SITE_PARTS files), ref/ (the original gymnasium-robotics envs, for bench_envs and
# evaluate, in REF_PARTS files) and warp/ (warp-lang 1.18.0, MJX-Warp's runtime: its wheel less the CPU
# JIT, warp.so xz-compressed, in WARP_PARTS files; experiments/gpu/warp-parts.sh: minutes the first time,
# then cached). Parts of similar size (experiments/gpu/parts.sh) travel a few at a time beside the tree.
# experiments/gpu_benchmarks.sh unpacks and installs them; a rebuild keeps .gpu/cache/ (docs/GPU.md).
# The MuJoCo viewer (experimental/), MJX's test data and the asset trees of non-Fetch robots are left out
# to keep the bundle small (gymnasium_robotics imports pettingzoo for its multi-agent envs at import time,
# so it is packed too).
SITE_PARTS ?= 2
REF_PARTS ?= 1
WARP_PARTS ?= 11
GPU_PIP = $(PY) -m pip install -q --no-deps --no-compile --python-version 3.12 --only-binary=:all: \
	--platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64
gpu-bundle:
	rm -rf .gpu/build .gpu/site .gpu/ref .gpu/warp && mkdir -p .gpu/build/site .gpu/build/ref
	$(GPU_PIP) --target .gpu/build/site mujoco==3.17.0 mujoco-mjx==3.17.0 brax==0.14.2 jaxopt==0.8.5 trimesh==5.2.5 \
		tensorboardX==2.6.5 glfw==2.11.1 pyopengl==4.0.0 ml_collections==1.1.0
	$(GPU_PIP) --target .gpu/build/ref mujoco==3.11.0 gymnasium==1.4.0 gymnasium-robotics==1.4.2 farama-notifications==0.0.6 pettingzoo==1.28.0
	rm -rf .gpu/build/site/mujoco/experimental .gpu/build/site/mujoco/mjx/test_data .gpu/build/ref/mujoco/experimental
	cd .gpu/build/ref/gymnasium_robotics/envs/assets && rm -rf kitchen_franka adroit_hand stls/hand
	tar czf .gpu/build/site.tgz -C .gpu/build/site . && tar czf .gpu/build/ref.tgz -C .gpu/build/ref .
	bash experiments/gpu/parts.sh cut .gpu/build/site.tgz .gpu/site $(SITE_PARTS)
	bash experiments/gpu/parts.sh cut .gpu/build/ref.tgz .gpu/ref $(REF_PARTS)
	rm -rf .gpu/build
	bash experiments/gpu/warp-parts.sh .gpu/warp $(WARP_PARTS)
