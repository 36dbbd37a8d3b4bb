"""experiments/gpu_benchmarks.sh without a GPU: the bundle it installs from parts that come over in several
transfers, and the caches it carries from one host to the next."""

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


def test_the_bundle_comes_over_in_parts_and_each_package_installs_once_all_its_parts_are_there(tmp_path):
    repo, home, keep = tmp_path / "repo", tmp_path / "home", tmp_path / "keep"
    (repo / "experiments" / "gpu").mkdir(parents=True)
    home.mkdir()
    shutil.copy(ROOT / "experiments" / "gpu_benchmarks.sh", repo / "experiments")
    parts = ROOT / "experiments" / "gpu" / "parts.sh"
    shutil.copy(parts, repo / "experiments" / "gpu")
    bundle = tmp_path / "bundle"
    for name, package, n in (("site", "mujoco", 2), ("ref", "gymnasium_robotics", 1)):
        files = tmp_path / "build" / name / package
        files.mkdir(parents=True)
        (files / "__init__.py").write_text(f"NAME = {name!r}\n" + "# padding\n" * 2000)  # ~20 kB: both parts hold some
        subprocess.run(["tar", "czf", str(tmp_path / f"{name}.tgz"), "-C", str(files.parent), "."], check=True)
        subprocess.run(["bash", str(parts), "cut", f"{name}.tgz", f"bundle/{name}", str(n)], cwd=tmp_path, check=True)
    assert sorted(p.name for p in (bundle / "site").iterdir()) == ["NPARTS", "SHA256", "p00", "p01", "parts.sh"]

    def transfer(**chosen: list[str]) -> None:
        """The repository's .gpu/ holds the chosen parts of each package, with its NPARTS and SHA256."""
        shutil.rmtree(repo / ".gpu", ignore_errors=True)
        for name, names in chosen.items():
            (repo / ".gpu" / name).mkdir(parents=True)
            for f in ("NPARTS", "SHA256", *names):
                copy = shutil.copytree if (bundle / name / f).is_dir() else shutil.copy
                copy(bundle / name / f, repo / ".gpu" / name / f)

    transfer(site=["p00"], ref=["p00"])
    timing = run_script(repo, home, tmp_path / "out1", GPU_PARTS=str(keep), CACHE_MB="0")
    assert "unpack-ref" in timing and "unpack-site" not in timing and not (repo / "site").exists()
    ref = subprocess.run([str(repo / "ref" / "python"), "-c", "import gymnasium_robotics as g, sys; print(g.NAME, sys.path[1])"],
                         capture_output=True, text=True, check=True)  # fmt: skip
    assert ref.stdout.split() == ["ref", str(repo / "ref" / "py")]
    transfer(site=["p01"])  # the other half of site, in a later transfer to the same host
    timing = run_script(repo, home, tmp_path / "out2", GPU_PARTS=str(keep), CACHE_MB="0")
    assert "unpack-site" in timing and (repo / "site" / "mujoco" / "__init__.py").read_text().startswith("NAME = 'site'")

    shutil.rmtree(repo / "site")
    part = bundle / "site" / "p01" / "part.01"
    part.write_bytes(part.read_bytes()[:-1] + b"x")  # a damaged part: the joined file does not match SHA256
    transfer(site=["p00", "p01"])
    env = {**os.environ, "HOME": str(home), "GPU_SITE": str(repo / "site"), "GPU_REF": str(repo / "ref"),
           "GPU_PARTS": str(tmp_path / "keep2"), "CACHE_MB": "0"}  # fmt: skip
    done = subprocess.run(["bash", "experiments/gpu_benchmarks.sh", str(tmp_path / "out3")], cwd=repo, env=env,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 1 and "site.tgz: checksum mismatch" in done.stdout
    assert not (repo / "site").exists() and not (tmp_path / "keep2" / "site.tgz").exists()
