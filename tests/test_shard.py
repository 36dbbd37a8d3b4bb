"""Runs split over several devices (forced CPU host devices) train exactly as on one.

XLA_FLAGS must be set before JAX starts, so every run happens in a subprocess:
``DRIVER`` calls ``phes_jax.run.main`` once per command line (one interpreter
start for several runs) and writes each exit status and stderr to a JSON file.
"""

import json
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phes_jax import run, runlog

ROOT = Path(__file__).resolve().parents[1]
# Tiny E0 on PointReach: 3 epochs, checkpoints after epochs 2 and 3.
TINY = [
    "--exp", "E0", "--env", "PointReach", "--num-envs", "4", "--epochs", "3", "--cycles", "2", "--updates", "10",
    "--batch-size", "32", "--eval-episodes", "4", "--checkpoint-every", "2",
    "--set", "network.hidden=16", "--set", "network.layers=1",
]  # fmt: skip
# Cheaper XLA:CPU code generation: compiling dominates these runs.
FAST = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
# The sharded programs differ from the one-device program in fusion and reduction order only.
RTOL, ATOL = 1e-5, 1e-6

DRIVER = """
import contextlib, io, json, sys
from phes_jax import run
argvs, out, check_only = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3] == "check"
if check_only:
    def execute(plan):
        raise AssertionError("execute() reached: the input should have been rejected before any compilation")
    run.execute = execute
results = []
for argv in argvs:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = run.main(argv)
    results.append({"status": status, "stderr": err.getvalue()})
    with open(out, "w") as f:
        json.dump(results, f)
"""


def env_with(devices: int) -> dict[str, str]:
    """The environment of a subprocess that sees ``devices`` CPU devices and imports this checkout."""
    flags = f"--xla_force_host_platform_device_count={devices} {FAST}"
    return {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": flags, "PYTHONPATH": str(ROOT)}


def drive(tmp: Path, argvs: list[list[str]], devices: int = 2, check_only: bool = False) -> list[dict]:
    """Runs ``run.main`` on each command line in one subprocess with ``devices`` devices."""
    out = tmp / f"driver-{len(list(tmp.glob('driver-*')))}.json"
    mode = "check" if check_only else "train"
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER, json.dumps(argvs), str(out), mode],
        capture_output=True, text=True, env=env_with(devices), cwd=tmp, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


def train_argv(out: Path, cache: Path, *extra: str) -> list[str]:
    return [*TINY, "--out", str(out), "--compile-cache", str(cache), *extra]


def learning_rows(folder: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in runlog.read_rows(folder)]


def assert_same_rows(rows: list[dict], reference: list[dict]) -> None:
    """Same (epoch, seed) rows in the same order, every metric within the tolerance."""
    assert [(r["epoch"], r["seed"]) for r in rows] == [(r["epoch"], r["seed"]) for r in reference]
    for row, ref in zip(rows, reference):
        assert row.keys() == ref.keys()
        for key in ref:
            where = f"{key}, epoch {row['epoch']}, seed {row['seed']}"
            np.testing.assert_allclose(row[key], ref[key], rtol=RTOL, atol=ATOL, err_msg=where)


def mesh_of(folder: Path) -> dict:
    summary = json.loads((folder / run.SUMMARY_FILE).read_text())
    return {"mesh": summary["mesh"], "devices": summary["devices"], "processes": summary["processes"]}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two seeds on one device and on two; one seed on two devices (its envs split); one driver process."""
    base = tmp_path_factory.mktemp("shard")
    cache = base / "xla"
    folders = {"one": base / "one", "runs": base / "runs", "envs": base / "envs"}
    results = drive(
        base,
        [
            train_argv(folders["one"], cache, "--seeds", "2", "--devices", "1"),
            train_argv(folders["runs"], cache, "--seeds", "2"),
            train_argv(folders["envs"], cache, "--seeds", "1"),
        ],
    )
    for result in results:
        assert result["status"] == 0, result["stderr"][-3000:]
    return base, cache, folders


@pytest.mark.slow
def test_seeds_split_over_two_devices_give_the_one_device_metrics(runs):
    _, _, folders = runs
    assert mesh_of(folders["one"]) == {"mesh": {"runs": 1, "envs": 1}, "devices": 1, "processes": 1}
    assert mesh_of(folders["runs"]) == {"mesh": {"runs": 2, "envs": 1}, "devices": 2, "processes": 1}
    reference = learning_rows(folders["one"])
    assert [(r["epoch"], r["seed"]) for r in reference] == [(e, s) for e in (1, 2, 3) for s in (0, 1)]
    # the two seeds differ far beyond the tolerance, so a permuted or duplicated seed would fail below
    for epoch in (1, 2, 3):
        seed0, seed1 = (r for r in reference if r["epoch"] == epoch)
        assert not np.isclose(seed0["train/critic_loss"], seed1["train/critic_loss"], rtol=100 * RTOL)
        assert not np.isclose(seed0["eval/final_distance"], seed1["eval/final_distance"], rtol=100 * RTOL)
    assert_same_rows(learning_rows(folders["runs"]), reference)


@pytest.mark.slow
def test_one_seed_split_over_two_devices_by_its_envs_gives_the_one_device_metrics(runs):
    _, _, folders = runs
    assert mesh_of(folders["envs"]) == {"mesh": {"runs": 1, "envs": 2}, "devices": 2, "processes": 1}
    # seed 0 has the same key whatever the number of seeds
    seed0 = [r for r in learning_rows(folders["one"]) if r["seed"] == 0]
    assert_same_rows(learning_rows(folders["envs"]), seed0)


def resumable_copy(source: Path, target: Path) -> Path:
    """``source`` as it was after its checkpoint of epoch 2 (the epoch-3 checkpoint removed)."""
    shutil.copytree(source, target)
    shutil.rmtree(target / "checkpoints" / "3")
    return target


@pytest.mark.slow
def test_a_two_device_checkpoint_resumes_on_one_device(runs, tmp_path):
    base, cache, folders = runs
    out = resumable_copy(folders["runs"], tmp_path / "resumed")
    (result,) = drive(tmp_path, [train_argv(out, cache, "--seeds", "2", "--devices", "1", "--resume")])
    assert result["status"] == 0, result["stderr"][-3000:]
    assert "resuming" in result["stderr"] and "after epoch 2" in result["stderr"]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["2", "3"]
    assert_same_rows(learning_rows(out), learning_rows(folders["one"]))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_resume_a_run_and_process_0_alone_writes_the_metrics(runs, tmp_path):
    """Two processes of two devices each: the seeds split over the processes, each seed's envs over its devices."""
    _, _, folders = runs
    out = resumable_copy(folders["runs"], tmp_path / "two-processes")
    address = f"localhost:{free_port()}"
    procs = [
        subprocess.Popen(
            [
                sys.executable, "-m", "phes_jax.run", *train_argv(out, tmp_path / "xla", "--seeds", "2", "--resume"),
                "--coordinator", address, "--num-processes", "2", "--process-id", str(i),
            ],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env_with(2), cwd=tmp_path,
        )  # fmt: skip
        for i in range(2)
    ]
    errs = [p.communicate(timeout=600)[1] for p in procs]
    for p, err in zip(procs, errs):
        assert p.returncode == 0, err[-3000:]
    assert "4 device(s) of 2 processes: the runs split over 2, each run's envs over 2" in errs[1]
    assert "outputs in" in errs[0] and "outputs in" not in errs[1]
    assert mesh_of(out) == {"mesh": {"runs": 2, "envs": 2}, "devices": 4, "processes": 2}
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["2", "3"]
    # each row once: process 1 appended nothing
    assert_same_rows(learning_rows(out), learning_rows(folders["one"]))


# (extra options, pattern of the one error line); 2 devices
BAD = [
    (["--seeds", "3"], r"'seeds': 3 seeds divide neither over nor into the 2 devices; .*, or --devices 1$"),
    (
        ["--seeds", "1", "--sweep", "ddpg.gamma=0.9,0.95,0.98"],
        r"'seeds': 3 runs \(3 sweep points x 1 seed\) divide neither over nor into the 2 devices",
    ),
    (["--seeds", "1", "--num-envs", "3"], r"'num_envs': 3 does not divide over the 2 devices of each run"),
    (["--seeds", "1", "--eval-episodes", "5"], r"'eval_episodes': 5 does not divide over the 2 devices of each run"),
    (["--seeds", "2", "--devices", "3"], r"--devices 3: only 2 cpu device\(s\) are available"),
    (["--devices", "0"], r"--devices must be 'all' or a positive integer, got '0'"),
    (["--num-processes", "2", "--process-id", "2"], r"--process-id 2 is out of range for --num-processes 2"),
    (["--process-id", "first"], r"--process-id must be a non-negative integer"),
]


@pytest.fixture(scope="module")
def rejected(tmp_path_factory):
    """The driver's result for each of ``BAD``, all in one subprocess that must not reach training."""
    base = tmp_path_factory.mktemp("bad")
    return drive(base, [[*TINY, "--out", str(base / "run"), *extra] for extra, _ in BAD], check_only=True)


@pytest.mark.parametrize("case", range(len(BAD)), ids=[" ".join(extra) for extra, _ in BAD])
def test_what_does_not_divide_over_the_devices_exits_2_before_compiling(rejected, case):
    result, (_, message) = rejected[case], BAD[case]
    errors = [line for line in result["stderr"].splitlines() if line.startswith("phes_jax.run: error:")]
    assert result["status"] == 2 and len(errors) == 1, result["stderr"]
    assert re.search(message, errors[0]), errors[0]
