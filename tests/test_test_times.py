"""experiments.test_times: the per-test compile and child-process seconds tests/conftest.py records, read back."""

import shutil
import subprocess
import sys
from pathlib import Path

from experiments import test_times

ROOT = Path(__file__).resolve().parents[1]

INNER = '''
import subprocess
import sys

import jax
import jax.numpy as jnp


def test_compiles():
    jax.jit(lambda x: jnp.sin(x) * 2)(jnp.ones(3)).block_until_ready()


def test_child():
    burn = "import time\\nt = time.process_time()\\nwhile time.process_time() - t < 0.5: pass"
    subprocess.run([sys.executable, "-c", burn], check=True)


def test_plain():
    assert sum(range(10)) == 45


def test_fails():
    assert False
'''


def test_each_test_case_carries_its_compile_and_child_seconds(tmp_path):
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_inner.py").write_text(INNER)
    junit = tmp_path / "junit.xml"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={junit}", "test_inner.py"]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 1, done.stdout[-2000:]  # test_fails fails, the rest pass
    record = test_times.parse_junit(junit)
    assert (record["test_count"], record["failures"], record["errors"]) == (4, 1, 0)
    rows = {name.split("::")[1]: values for name, *values in record["tests"]}
    assert all(name.startswith("test_inner.py::") for name, *_ in record["tests"])
    seconds, compile_s, child_s = zip(*(rows[k] for k in ("test_compiles", "test_child", "test_plain")))
    assert compile_s[0] > 0.005 and compile_s[1] == compile_s[2] == 0.0
    assert child_s[1] >= 0.45 and child_s[0] < 0.05 and child_s[2] < 0.05
    assert seconds[1] >= 0.45 and compile_s[0] <= seconds[0]
    files = test_times.by_file(record["tests"])
    assert list(files) == ["test_inner.py"] and files["test_inner.py"]["tests"] == 4
    assert abs(files["test_inner.py"]["children_cpu_s"] - sum(v[2] for v in rows.values())) < 1e-9
