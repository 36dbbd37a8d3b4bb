"""The ``phes_jax.run`` command: bad input exits 2 before compiling; a run writes every output and resumes."""

import dataclasses
import json
import os
import platform
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from phes_jax import config as cfg
from phes_jax import report, run, runlog
from phes_jax.checkpoint import saved_epochs
from tests.conftest import FAST_ENV

# A tiny E0 on PointReach whose epochs each take a noticeable moment (so a kill lands mid-run).
TINY = [
    "--exp", "E0", "--env", "PointReach", "--num-envs", "4", "--seeds", "2", "--epochs", "6",
    "--cycles", "5", "--updates", "100", "--batch-size", "64", "--eval-episodes", "10", "--checkpoint-every", "2",
    "--set", "network.hidden=32", "--set", "network.layers=1",
]  # fmt: skip


@pytest.fixture
def no_training(monkeypatch):
    """Fails the test if the command gets as far as training (bad input must stop before)."""

    def forbidden(plan):
        raise AssertionError("execute() reached: the input should have been rejected before any compilation")

    monkeypatch.setattr(run, "execute", forbidden)


def error_line(capsys, argv):
    assert run.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("phes_jax.run: error:")]
    assert len(errors) == 1, err
    return errors[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--exp", "E9"], "unknown experiment 'E9'"),
        (["--env", "FetchPsh"], "unknown environment 'FetchPsh'"),
        (["--num-env", "4"], "unrecognized arguments: --num-env"),
        (["--set", "replay.alpah=0.5"], "unknown option 'replay.alpah'"),
        (["--set", "replay.alpha"], "expected KEY=VALUE"),
        (["--num-envs", "0"], "'num_envs': must be >= 1"),
        (["--epochs", "-2"], "'epochs': must be >= 1"),
        (["--batch-size", "12.5"], "'batch_size': must be an integer"),
        (["--cycles", "ten"], "'cycles_per_epoch': must be an integer"),
        (["--batch-size", "5000", "--set", "replay.capacity=3000"], "larger than the buffer can hold"),
        (["--num-envs", "200", "--set", "replay.capacity=3000"], "cannot hold one cycle"),
        (["--sweep", "network.hidden=64,128"], "shape-defining.*separate run"),
        (["--sweep", "replay.alpha=0.5,2"], "alpha"),
        (["--set", "env.max_stepp=0.2"], "max_stepp"),
        (["--time-limit", "0.5"], "argument --time-limit: expected a number >= 1, got '0.5'"),
        (["--until-success", "-0.1"], "argument --until-success: expected a number >= 0, got '-0.1'"),
        (["--sustain", "2"], "--sustain goes with --until-success"),
        (["--until-success", "0.9", "--sustain", "0"], "argument --sustain: expected an integer >= 1, got '0'"),
        (["--resume"], "--resume needs --out"),
        (["--stop-after", "0"], "argument --stop-after: expected an integer >= 1, got '0'"),
        (["--out", "/proc/x"], "--out /proc/x cannot be written"),
        (["--out", "/etc/hostname/run"], "cannot be written: /etc/hostname is not a folder"),
        (["--env", "FetchPush", "--set", "env.impl=cuda"], "'impl': must be 'auto' or one of"),
        (["--env", "FetchSlide", "--set", "env.impl=jax", "--set", "env.puck=cylinder"], "needs impl='c' or 'warp'"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, no_training, argv, message):
    line = error_line(capsys, argv if "--env" in argv else ["--env", "PointReach", *argv])
    assert re.search(message, line), line


def test_memory_error_says_how_much(capsys, no_training):
    line = error_line(capsys, ["--env", "PointReach", "--set", "replay.capacity=10000000000"])
    need = float(line.split("needs ")[1].split(" GiB")[0])
    # 1e10 steps / T = 30 episodes x (31 x (obs 4 + ag 2) + 30 x (goal 2 + action 2)) float32: 380 GiB
    assert 300 < need < 450, line
    assert "lower replay.capacity" in line


def test_out_folder_holding_another_run(capsys, no_training, tmp_path):
    saved = cfg.from_dict(cfg.merge(cfg.merge(cfg.load_preset("E1"), cfg.load_preset("cpu")), {"env": "PointReach"}))
    (tmp_path / run.CONFIG_FILE).write_text(cfg.dumps(saved))
    line = error_line(capsys, ["--env", "PointReach", "--out", str(tmp_path)])
    assert "holds a different run" in line and "replay.kind" in line and "--resume" in line
    line = error_line(capsys, ["--env", "PointReach", "--out", str(tmp_path), "--resume"])
    assert "holds a different run" in line
    line = error_line(capsys, ["--exp", "E1", "--env", "PointReach", "--out", str(tmp_path)])
    assert "holds this run already; pass --resume" in line
    # the description is free text: a reworded one leaves it the same run
    (tmp_path / run.CONFIG_FILE).write_text(cfg.dumps(dataclasses.replace(saved, description="E1 in other words")))
    line = error_line(capsys, ["--exp", "E1", "--env", "PointReach", "--out", str(tmp_path)])
    assert "holds this run already; pass --resume" in line


def test_a_run_folder_in_use_by_another_process_is_refused(capsys, monkeypatch, tmp_path):
    saved = cfg.from_dict(cfg.merge(cfg.load_preset("E0"), cfg.merge(cfg.load_preset("cpu"), {"env": "PointReach"})))
    (tmp_path / run.CONFIG_FILE).write_text(cfg.dumps(saved))
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; from phes_jax import run; "
         f"lock = run.hold_run_folder(Path({str(tmp_path)!r})); print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=FAST_ENV,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        executed = []

        def execute(plan):
            # while the run executes, it holds the folder itself
            with pytest.raises(cfg.ConfigError, match=f"in use by another run \\(process {os.getpid()} on "):
                run.hold_run_folder(tmp_path)
            executed.append(plan)
            return 0

        monkeypatch.setattr(run, "execute", execute)
        argv = ["--env", "PointReach", "--out", str(tmp_path), "--resume"]
        for extra in ([], ["--dry-run"]):
            line = error_line(capsys, argv + extra)
            assert f"is in use by another run (process {holder.pid} on " in line and "then --resume" in line, line
        assert not executed
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    # the holder has ended: its lock went with it, and the run goes ahead holding the folder itself
    assert run.main(argv) == 0 and len(executed) == 1
    assert (tmp_path / run.LOCK_FILE).read_text() == f"process {os.getpid()} on {platform.node()}\n"
    assert executed[0].lock.closed  # released when the run ends
    run.hold_run_folder(tmp_path).close()


def test_dry_run_creates_nothing(tmp_path):
    assert run.main(["--env", "PointReach", "--out", str(tmp_path / "new"), "--dry-run"]) == 0
    assert not (tmp_path / "new").exists()


def test_dry_run_prints_the_resolved_config_and_says_cpu(capsys):
    assert run.main(["--env", "PointReach", "--set", "replay.alpha=0.3", "--dry-run"]) == 0
    out = capsys.readouterr()
    assert "running on the CPU with the small CPU default" in out.err
    assert "replay.alpha = 0.3  (traced)" in out.out
    assert "num_envs = 20" in out.out  # the CPU default


# the schedule sentence of a run's description (run.schedule_text), read back independently of how it is written
SCHEDULE = re.compile(
    r"This run: (\d+) envs, (\d+) updates of batch (\d+) per cycle, (\d+) cycles per epoch, (\d+) epochs, (\d+) "
    r"evaluation episodes per epoch, replay capacity ([\d,]+), (\d+) seeds?\."
)
SETTINGS = ("num_envs", "updates_per_cycle", "batch_size", "cycles_per_epoch", "epochs", "eval_episodes",
            "replay.capacity", "seeds")  # fmt: skip
RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"


def described(description: str) -> dict:
    """The settings a description states: its schedule sentence's, and every ``key=value (preset: value)`` set apart
    from the preset, as ``{key: (value, preset's)}``."""
    match = SCHEDULE.search(description)
    assert match, description
    schedule = {k: int(v.replace(",", "")) for k, v in zip(SETTINGS, match.groups())}
    tail = description[match.end():]
    items = re.findall(r"([\w.]+)=(\S+?)(?: \(\w+: ([^)]+)\))?(?:, |\.$)", tail.split(": ", 1)[-1])
    assert tail.startswith(" Apart from preset ") or tail.startswith(" As preset "), tail
    apart = {k: (json.loads(v), json.loads(p) if p else None) for k, v, p in items}
    return {"schedule": schedule, "apart": apart}


def test_a_runs_description_states_its_own_settings_beside_its_presets_text():
    args = run.build_parser().parse_args(["--exp", "E1", "--env", "FetchPush", "--size", "full", "--num-envs", "16",
                                          "--set", "updates_per_cycle=40", "--set", "batch_size=256",
                                          "--set", "replay.alpha=0.0", "--set", "env.impl=c"])  # fmt: skip
    config = run.resolve_config(args, None)
    preset = cfg.load_preset("E1")
    assert config.description.startswith(preset["description"] + ". This run: ")
    stated = described(config.description)
    flat = dict(cfg.flatten(cfg.to_dict(config)))
    assert stated["schedule"] == {k: flat[k] for k in SETTINGS}
    assert stated["schedule"]["num_envs"] == 16 and stated["schedule"]["batch_size"] == 256
    # every key set apart from the preset, and no other, with the preset's value beside it
    assert stated["apart"] == {"num_envs": (16, 256), "updates_per_cycle": (40, 270), "batch_size": (256, 4864),
                               "replay.alpha": (0.0, 0.6), "env.impl": ("c", None)}  # fmt: skip
    # the preset as it is: its text, its schedule, nothing apart
    same = run.resolve_config(run.build_parser().parse_args(["--exp", "E1", "--size", "full", "--set", "env.impl=c"]), None)
    assert described(same.description)["schedule"]["num_envs"] == preset["num_envs"]
    assert described(same.description)["apart"] == {"env.impl": ("c", None)}
    # a resume with no other option keeps the saved description
    saved = {**cfg.to_dict(config), "description": "saved"}
    assert run.resolve_config(run.build_parser().parse_args(["--resume"]), saved).description == "saved"


def test_every_committed_run_config_describes_the_runs_own_settings():
    """Each committed run folder's config.json says in its description what its envs, updates, batch, cycles,
    epochs, evaluation episodes, buffer and seeds were, and every figure of envs or of updates of a batch in it is
    the run's own, or the preset's value of a key it states was set apart."""
    paths = sorted(RESULTS.rglob(run.CONFIG_FILE))
    assert len(paths) >= 29
    for path in paths:
        data = json.loads(path.read_text())
        flat, text = dict(cfg.flatten(data)), data["description"]
        stated = described(text)
        assert stated["schedule"] == {k: flat[k] for k in SETTINGS}, path
        for key, (value, _) in stated["apart"].items():
            assert flat[key] == value, (path, key)

        def allowed(key):
            return {flat[key]} | ({stated["apart"][key][1]} if key in stated["apart"] else set())

        for n in re.findall(r"(\d[\d,]*) envs\b", text):
            assert int(n.replace(",", "")) in allowed("num_envs"), (path, n)
        for u, b in re.findall(r"(\d[\d,]*) updates of batch (\d[\d,]*)", text):
            assert int(u.replace(",", "")) in allowed("updates_per_cycle"), (path, u)
            assert int(b.replace(",", "")) in allowed("batch_size"), (path, b)


def cli(out, *extra, cache):
    return [sys.executable, "-m", "phes_jax.run", *TINY, "--out", str(out), "--compile-cache", str(cache), *extra]


def learning_columns(rows):
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A complete tiny run (its compiled epoch lands in a cache the other runs reuse)."""
    base = tmp_path_factory.mktemp("cli")
    out, cache = base / "full", base / "xla"
    proc = subprocess.run(cli(out, cache=cache), capture_output=True, text=True, cwd=base, env=FAST_ENV, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, cache, proc


@pytest.mark.slow
def test_a_run_writes_every_output(finished):
    out, _, proc = finished
    for name in [run.CONFIG_FILE, runlog.JSONL, runlog.CSV, run.SUMMARY_FILE, *report.CURVES]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for seed in (0, 1):
        assert list((out / runlog.TB / f"seed_{seed}").glob("events.out.tfevents.*"))
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["4", "6"]
    rows = runlog.read_rows(out)
    assert [(r["epoch"], r["seed"]) for r in rows] == [(e, s) for e in range(1, 7) for s in (0, 1)]
    needed = {
        "eval/success", "train/success", "train/critic_loss", "train/actor_loss", "train/q_mean",
        "train/td_abs_mean", "replay/priority_mean", "replay/priority_max", "replay/ess", "replay/is_weight_min",
        "replay/is_weight_max", "train/env_steps", "train/updates", "time/sps", "time/wall_s",
    }  # fmt: skip
    assert needed <= set(rows[0])
    with open(out / runlog.CSV) as f:
        assert len(f.read().strip().splitlines()) == 1 + len(rows)
    summary = json.loads((out / run.SUMMARY_FILE).read_text())
    final = summary["final"]["eval/success"]
    assert final["mean"] == pytest.approx(np.mean([r["eval/success"] for r in rows if r["epoch"] == 6]))
    assert final["ci95"][0] <= final["mean"] <= final["ci95"][1]
    assert summary["params"]["actor"] > 0 and summary["sps_median"] > 0 and summary["wall_time_s"] > 0
    assert summary["host"] == report.host()  # this machine, which trained it
    assert json.loads((out / run.CONFIG_FILE).read_text())["env"] == "PointReach"
    assert "final eval success" in proc.stderr


def test_host_names_the_cpu_model_and_the_cpus_this_process_may_use(tmp_path, monkeypatch):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: Vendor\nmodel name\t: Model X 9000 @ 3.0GHz\n\n"
                       "processor\t: 1\nmodel name\t: Model X 9000 @ 3.0GHz\n")  # fmt: skip
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 3, 5}, raising=False)
    assert report.host(cpuinfo) == {"cpu": "Model X 9000 @ 3.0GHz", "cpus": 3}
    # without a model name (another OS, a CPU whose /proc/cpuinfo has none): what platform says, else the architecture
    monkeypatch.setattr(platform, "processor", lambda: "")
    assert report.host(tmp_path / "absent")["cpu"] == platform.machine() != ""
    cpuinfo.write_text("processor\t: 0\nHardware\t: board\n")
    assert report.host(cpuinfo)["cpu"] == platform.machine()
    assert report.host_label({"host": {"cpu": "Model X", "cpus": 2}}) == "Model X, 2 CPUs"
    assert report.host_label({"device": "cpu"}) == "not recorded"


# One seed x two sweep points: the same vmapped program as two seeds, so the cached compile serves. A discount of
# 3e16 without target smoothing or return clipping overflows float32 within a few epochs.
DIVERGE = ["--seeds", "1", "--sweep", "ddpg.gamma=0.98,3e16", "--set", "ddpg.polyak=0", "--set", "ddpg.clip_return=inf"]
# the tiny runs the tests below stop part way: name: (the first leg's options, the resume's; None: not resumed)
LEGS = {
    "killed": ([], ["--resume"]),  # SIGKILLed once it has logged its third epoch
    "paused": (["--stop-after", "3"], ["--resume"]),
    # a second is gone before the first epoch ends: that epoch runs, no other does; every eval success is >= 0, so
    # the mean of the last 2 (epoch 1's, kept with its checkpoint, and epoch 2's) ends the resumed run after its
    # first epoch, as a finished run
    "timed": (["--time-limit", "1"], ["--resume", "--until-success", "0", "--sustain", "2"]),
    "sweep": (["--checkpoint-every", "1", *DIVERGE], None),
}


def start(argv, cwd, log):
    """``argv`` started in ``cwd``, its stderr written to the file ``log``: ``(process, log)``."""
    with open(log, "w") as err:
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, cwd=cwd, env=FAST_ENV), log


def finish(started):
    """Waits for a process from :func:`start`: ``(return code, its stderr)``."""
    proc, log = started
    proc.wait(timeout=600)
    return proc.returncode, log.read_text()


def progress(out):
    """What a run folder holds: the epochs logged, the checkpoint folders' names and the complete checkpoints."""
    names = sorted(p.name for p in (out / "checkpoints").iterdir()) if (out / "checkpoints").is_dir() else []
    return {"epochs": {r["epoch"] for r in runlog.read_rows(out)}, "names": names,
            "saved": saved_epochs(out / "checkpoints")}  # fmt: skip


@pytest.fixture(scope="module")
def legs(finished):
    """The runs of ``LEGS`` off ``finished``'s compile cache: every first leg at once (each process runs mostly on one
    core), the one to kill SIGKILLed after its third epoch, then every resume at once. Per run: ``out``, ``first``
    and ``resumed`` (return code, stderr) and ``progress`` (:func:`progress` between the legs)."""
    full, cache, _ = finished
    base = full.parent / "legs"
    base.mkdir()
    runs = {name: {"out": base / name} for name in LEGS}
    procs = {}
    try:
        for name, (extra, _) in LEGS.items():
            procs[name] = start(cli(runs[name]["out"], *extra, cache=cache), base, base / f"{name}.err")
        victim, deadline = procs["killed"][0], time.time() + 300
        while len(runlog.read_rows(runs["killed"]["out"])) < 6 and victim.poll() is None and time.time() < deadline:
            time.sleep(0.01)
        victim.send_signal(signal.SIGKILL)
        for name, leg in runs.items():
            leg["first"] = finish(procs[name])
            leg["progress"] = progress(leg["out"])
        for name, (_, resume) in LEGS.items():
            if resume is not None:
                procs[name] = start(cli(runs[name]["out"], *resume, cache=cache), base, base / f"{name}.resumed.err")
        for name, (_, resume) in LEGS.items():
            if resume is not None:
                runs[name]["resumed"] = finish(procs[name])
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return runs


@pytest.mark.slow
def test_resume_after_sigkill_loses_and_repeats_no_epoch(finished, legs):
    reference, leg = finished[0], legs["killed"]
    out, done = leg["out"], leg["progress"]["epochs"]
    assert leg["first"][0] == -signal.SIGKILL, "the kill should land mid-run, before the run ends"
    assert 3 <= max(done) < 6, f"the kill should land mid-run, after epoch 3; epochs written: {sorted(done)}"
    rc, stderr = leg["resumed"]
    assert rc == 0, stderr[-3000:]
    assert "resuming" in stderr
    rows = runlog.read_rows(out)
    assert [(r["epoch"], r["seed"]) for r in rows] == [(e, s) for e in range(1, 7) for s in (0, 1)]
    # the resumed run continues exactly where the checkpoint left off
    assert learning_columns(rows) == learning_columns(runlog.read_rows(reference))
    with open(out / runlog.CSV) as f:
        assert len(f.read().strip().splitlines()) == 1 + len(rows)


@pytest.mark.slow
def test_stop_after_pauses_at_a_checkpoint_and_resume_finishes_the_same_run(finished, legs):
    reference, leg = finished[0], legs["paused"]
    rc, stderr = leg["first"]
    assert rc == 0, stderr[-3000:]
    assert "stopped after epoch 3 of 6 (--stop-after)" in stderr and "final eval success" not in stderr
    assert leg["progress"]["epochs"] == {1, 2, 3}
    assert leg["progress"]["names"] == ["2", "3"]  # 3: off the every-2 schedule
    rc, stderr = leg["resumed"]
    assert rc == 0, stderr[-3000:]
    assert "resuming" in stderr and "final eval success" in stderr
    assert learning_columns(runlog.read_rows(leg["out"])) == learning_columns(runlog.read_rows(reference))


@pytest.mark.slow
def test_time_limit_pauses_after_the_epoch_that_ran_out_and_until_success_ends_the_run(finished, legs):
    reference, leg = finished[0], legs["timed"]
    out = leg["out"]
    rc, stderr = leg["first"]
    assert rc == 0, stderr[-3000:]
    assert "stopped after epoch 1 of 6 (--time-limit)" in stderr and "final eval success" not in stderr
    assert leg["progress"]["epochs"] == {1}
    assert leg["progress"]["saved"] == [1]
    rc, stderr = leg["resumed"]
    assert rc == 0, stderr[-3000:]
    assert "over the 2 evaluation(s) up to epoch 2 (--until-success)" in stderr
    assert "final eval success" in stderr
    assert saved_epochs(out / "checkpoints") == [1, 2]
    rows = runlog.read_rows(out)
    assert {r["epoch"] for r in rows} == {1, 2}
    assert learning_columns(rows) == learning_columns([r for r in runlog.read_rows(reference) if r["epoch"] <= 2])
    assert json.loads((out / run.SUMMARY_FILE).read_text())["epochs"] == 2


@pytest.mark.slow
def test_sweep_points_are_kept_apart_and_a_divergence_stops_the_run(legs):
    out = legs["sweep"]["out"]
    rc, stderr = legs["sweep"]["first"]
    assert rc == 1, stderr[-3000:]
    line = [x for x in stderr.splitlines() if "stopped:" in x]
    assert len(line) == 1, stderr[-3000:]
    match = re.search(
        r"stopped: epoch (\d+): (.*) \(seed 0, sweep point ddpg.gamma=3e\+16\); the last good checkpoint \(epoch (\d+)\)",
        line[0],
    )
    assert match, line[0]
    bad_epoch, what, kept = int(match.group(1)), match.group(2), int(match.group(3))
    assert bad_epoch >= 2 and kept == bad_epoch - 1
    assert "non-finite" in what or "loss" in what
    assert max(int(p.name) for p in (out / "checkpoints").iterdir()) == kept
    # each point has its own files, holding the good epochs only
    points = {p.name: runlog.read_rows(p) for p in (out / "points").iterdir()}
    assert set(points) == {"ddpg.gamma=0.98", "ddpg.gamma=3e+16"}
    for rows in points.values():
        assert [(r["epoch"], r["seed"]) for r in rows] == [(e, 0) for e in range(1, bad_epoch)]
    for name in points:
        for file in [runlog.CSV, run.SUMMARY_FILE, *report.CURVES]:
            assert (out / "points" / name / file).is_file(), (name, file)
    assert points["ddpg.gamma=0.98"][0]["train/q_mean"] != points["ddpg.gamma=3e+16"][0]["train/q_mean"]
    assert set(json.loads((out / run.SUMMARY_FILE).read_text())["points"]) == {"ddpg.gamma=0.98", "ddpg.gamma=3e+16"}


# FetchReach on each physics the trainer runs on a CPU: MuJoCo C (what "auto" picks here) and MJX-Warp, with
# the episode length each runs at. MJX-Warp's CPU kernels take ~0.4 s a control step for these 4 worlds, so its
# episodes are cut to 10 steps (a 50-step epoch of rollout and evaluation took ~43 s; 10 steps leave the kill
# ~8 s of the second epoch to land in); MuJoCo C keeps the task's 50.
PHYSICS = [
    pytest.param(([], "c", "mujoco-c", 50), id="mujoco-c"),
    pytest.param((["--set", "env.impl=warp", "--set", "env.episode_length=10"], "warp", "mjx-warp", 10),
                 id="mjx-warp", marks=pytest.mark.warp),  # fmt: skip
]


@pytest.fixture(scope="module")
def fetch_reach(request, tmp_path_factory):
    """FetchReach on one physics (``request.param``: overrides, impl, physics, episode length), two epochs under
    two vmapped seeds: a whole run, and the same run SIGKILLed once it has checkpointed its first epoch. The two
    processes run at once (each compiles its epoch, mostly on one core) and share a compile cache, as runs of
    phes_jax.run do by default; the resume of the killed one is the test's."""
    overrides, impl, physics, steps = request.param
    base = tmp_path_factory.mktemp(f"reach-{impl}")
    argv = [
        sys.executable, "-m", "phes_jax.run", "--exp", "E0", "--env", "FetchReach", "--num-envs", "2", "--seeds", "2",
        "--epochs", "2", "--cycles", "1", "--updates", "2", "--batch-size", "32", "--eval-episodes", "2",
        "--checkpoint-every", "1", "--set", "network.hidden=16", *overrides, "--compile-cache", str(base / "xla"),
    ]  # fmt: skip
    whole, killed, log = base / "whole", base / "killed", base / "whole.err"
    with open(log, "w") as err:
        reference = subprocess.Popen([*argv, "--out", str(whole)], stdout=subprocess.DEVNULL, stderr=err, cwd=base,
                                     env=FAST_ENV)  # fmt: skip
    victim = subprocess.Popen([*argv, "--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              cwd=base, env=FAST_ENV)  # fmt: skip
    try:
        deadline = time.time() + 900
        while not saved_epochs(killed / "checkpoints") and victim.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        victim.send_signal(signal.SIGKILL)
        victim.wait()
        reference.wait(timeout=900)
    finally:
        for proc in (reference, victim):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {"argv": argv, "base": base, "impl": impl, "physics": physics, "steps": steps, "whole": whole,
            "whole_rc": reference.returncode, "whole_stderr": log.read_text(), "killed": killed,
            "killed_rc": victim.returncode}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("fetch_reach", PHYSICS, indirect=True)
def test_fetch_reach_end_to_end_with_vmapped_seeds(fetch_reach):
    """The fused epoch under two vmapped seeds (MJX-Warp: one contact pool for 2 x 2 worlds; MuJoCo C: one host
    callback for them); every output is written and the choice of physics is saved with the run."""
    out, impl, physics = fetch_reach["whole"], fetch_reach["impl"], fetch_reach["physics"]
    assert fetch_reach["whole_rc"] == 0, fetch_reach["whole_stderr"][-3000:]
    for name in [run.CONFIG_FILE, runlog.JSONL, runlog.CSV, run.SUMMARY_FILE, *report.CURVES]:
        assert (out / name).is_file(), name
    assert f"FetchReach physics: {physics}" in fetch_reach["whole_stderr"]
    assert json.loads((out / run.CONFIG_FILE).read_text())["env_overrides"]["impl"] == impl
    assert json.loads((out / run.SUMMARY_FILE).read_text())["physics"] == physics
    rows = runlog.read_rows(out)
    assert [(r["epoch"], r["seed"]) for r in rows] == [(e, s) for e in (1, 2) for s in (0, 1)]
    assert all(r["train/overflow"] == 0.0 for r in rows)
    assert all(0.0 <= r["eval/success"] <= 1.0 and r["train/diverged"] == 0.0 for r in rows)
    assert rows[0]["train/env_steps"] == 2 * fetch_reach["steps"] and rows[0]["train/q_mean"] != rows[1]["train/q_mean"]


@pytest.mark.slow
@pytest.mark.parametrize("fetch_reach", PHYSICS, indirect=True)
def test_a_fetch_run_killed_mid_run_resumes_to_the_same_metrics(fetch_reach):
    """Checkpoint and resume on each physics' Data: a run killed in its second epoch, resumed, logs what an
    uninterrupted run logs (the physics and the training are deterministic on the CPU)."""
    out, impl, physics = fetch_reach["killed"], fetch_reach["impl"], fetch_reach["physics"]
    assert fetch_reach["whole_rc"] == 0, fetch_reach["whole_stderr"][-3000:]
    assert fetch_reach["killed_rc"] == -signal.SIGKILL, "the kill should land in the second epoch, before the run ends"
    assert saved_epochs(out / "checkpoints") == [1] and {r["epoch"] for r in runlog.read_rows(out)} == {1}
    resumed = subprocess.run([*fetch_reach["argv"], "--out", str(out), "--resume"], capture_output=True, text=True,
                             cwd=fetch_reach["base"], env=FAST_ENV, timeout=900)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resuming" in resumed.stderr and f"FetchReach physics: {physics}" in resumed.stderr
    assert json.loads((out / run.CONFIG_FILE).read_text())["env_overrides"]["impl"] == impl
    rows = runlog.read_rows(out)
    assert [(r["epoch"], r["seed"]) for r in rows] == [(e, s) for e in (1, 2) for s in (0, 1)]
    assert learning_columns(rows) == learning_columns(runlog.read_rows(fetch_reach["whole"]))
