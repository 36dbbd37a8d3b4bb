"""experiments/gpu_benchmarks.sh without a GPU: the caches it carries from one host to the next."""

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_script(repo: Path, home: Path, out: Path, **env) -> dict[str, str]:
    """Runs the script with no part from ``repo`` as the repository root; its ``timing.tsv`` as {step: value}."""
    full = {**os.environ, "HOME": str(home), "GPU_SITE": str(repo / "site"), "GPU_REF": str(repo / "ref"), **env}
    full.pop("PACK_TO", None)
    done = subprocess.run(["bash", "experiments/gpu_benchmarks.sh", str(out)], cwd=repo, env=full, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return dict(line.split("\t") for line in (out / "timing.tsv").read_text().splitlines())


def test_caches_go_back_out_and_come_in_on_the_next_host(tmp_path):
    repo = tmp_path / "repo"
    (repo / "experiments").mkdir(parents=True)
    shutil.copy(ROOT / "experiments" / "gpu_benchmarks.sh", repo / "experiments")
    first = tmp_path / "first"
    for name, text in (("warp/1.18.0/kernel.cubin", "kernel"), ("phes_jax/xla/program", "program")):
        (first / ".cache" / name).parent.mkdir(parents=True)
        (first / ".cache" / name).write_text(text)
    timing = run_script(repo, first, tmp_path / "out1")
    (missing,) = [k for k in timing if k.startswith("no-cache ")]
    name = missing.split()[1]
    assert "cache-saved" in timing and (tmp_path / "out1" / name).is_file()

    (repo / ".gpu" / "cache").mkdir(parents=True)
    shutil.copy(tmp_path / "out1" / name, repo / ".gpu" / "cache" / name)
    second = tmp_path / "second"
    second.mkdir()
    timing = run_script(repo, second, tmp_path / "out2", CACHE_MB="0")
    assert f"no-cache {name}" in timing and not (second / ".cache").exists()  # CACHE_MB=0: not read
    timing = run_script(repo, second, tmp_path / "out3")
    assert f"unpack-cache {name}" in timing
    assert (second / ".cache" / "warp" / "1.18.0" / "kernel.cubin").read_text() == "kernel"
    assert (second / ".cache" / "phes_jax" / "xla" / "program").read_text() == "program"

    timing = run_script(repo, second, tmp_path / "out4", CACHE_MB="1")  # du -m counts at least 1 MB
    assert "cache-too-large" in timing and "cache-saved" not in timing
    assert not (tmp_path / "out4" / name).exists() and not (tmp_path / "out4" / f"{name}.part").exists()
