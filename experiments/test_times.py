"""Where ``make test``'s time goes on a fresh machine: every test's seconds, split into compiling and the rest.

    python -m experiments.test_times --out experiments/results --label sequential
    python -m experiments.test_times --out /tmp --label try --rev HEAD~1

Clones ``--rev`` of this repository into a temporary folder and runs, as a
fresh machine would, ``make install reference-venv`` and then ``make test``
(CI's command) with ``--junitxml``, the home folder of the tests a new empty
one (no MJX-Warp kernel cache, no Matplotlib cache, no compile cache).
``tests/conftest.py`` records, for every test (its setup and teardown
included), the seconds spent lowering and compiling JAX programs in the test
process and the CPU seconds of the child processes it waited for (training
runs, the side environment of the original envs). Writes
``OUT/test_times_<label>.json``: the host, the load average before and after,
the install's and ``make test``'s wall clocks, pytest's own total, the
outcome counts and one row per test. docs/TESTS.md's tables are built from
these files (``python -m experiments.docs``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from phes_jax import report

ROOT = Path(__file__).resolve().parents[1]
PROG = "experiments.test_times"
COLUMNS = ("test", "s", "compile_s", "children_cpu_s")  # one row per test in the record's ``tests``


def parse_junit(path: Path) -> dict[str, Any]:
    """The outcome counts, pytest's total seconds and one ``COLUMNS`` row per test of a ``--junitxml`` file
    written with ``tests/conftest.py``'s properties (a test without them, one that errored before its setup, has
    0 for both)."""
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    rows = []
    for case in (c for s in suites for c in s.iter("testcase")):
        file = case.get("classname", "").replace(".", "/") + ".py"
        props = {p.get("name"): float(p.get("value")) for p in case.iter("property")}
        rows.append([f"{file}::{case.get('name')}", float(case.get("time", 0.0)), props.get("compile_s", 0.0),
                     props.get("children_cpu_s", 0.0)])  # fmt: skip
    counts = {k: sum(int(s.get(k, 0)) for s in suites) for k in ("failures", "errors", "skipped")}
    return {"test_count": len(rows), **counts, "pytest_s": sum(float(s.get("time", 0.0)) for s in suites),
            "tests": rows}  # fmt: skip


def by_file(rows: Sequence[Sequence[Any]]) -> dict[str, dict[str, float]]:
    """``{file: {"tests", "s", "compile_s", "children_cpu_s"}}`` summed over a record's test rows."""
    out: dict[str, dict[str, float]] = {}
    for name, *values in rows:
        entry = out.setdefault(name.split("::", 1)[0], dict.fromkeys(("tests", *COLUMNS[1:]), 0.0))
        entry["tests"] += 1
        for key, value in zip(COLUMNS[1:], values):
            entry[key] += value
    return out


def timed(cmd: Sequence[str], cwd: Path, env: dict[str, str]) -> tuple[float, subprocess.CompletedProcess]:
    """``(wall seconds, finished process)`` of ``cmd`` run in ``cwd`` with output captured."""
    t0 = time.perf_counter()
    proc = subprocess.run(list(cmd), cwd=cwd, env=env, capture_output=True, text=True)
    return time.perf_counter() - t0, proc


def measure(rev: str, label: str, work: Path) -> dict[str, Any]:
    """Clones ``rev`` into ``work``, installs and runs ``make test`` there; returns the record.

    Raises:
      SystemExit: the clone or the install failed (``make test`` failing is recorded, not raised: its counts say so).
    """
    commit = subprocess.run(["git", "rev-parse", rev], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    clone = work / "repo"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    subprocess.run(["git", "checkout", "-q", commit.strip()], cwd=clone, check=True)
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTEST_ADDOPTS")}
    load_before = os.getloadavg()
    install_s, proc = timed(["make", "install", "reference-venv"], clone, env)
    if proc.returncode:
        raise SystemExit(f"{PROG}: the install failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    home = work / "home"
    home.mkdir()
    junit = work / "junit.xml"
    test_env = {**env, "HOME": str(home), "PYTEST_ADDOPTS": f"--junitxml={junit}"}
    test_s, proc = timed(["make", "test"], clone, test_env)
    if not junit.is_file():
        raise SystemExit(f"{PROG}: make test wrote no junit file ({proc.returncode}):\n{proc.stdout[-3000:]}")
    return {
        "label": label,
        "commit": commit.strip(),
        "command": "make install reference-venv; make test",
        "host": report.host(),
        "load_average_1_5_15_before": load_before,
        "load_average_1_5_15_after": os.getloadavg(),
        "install_s": install_s,
        "make_test_s": test_s,
        "make_test_rc": proc.returncode,
        "summary_line": proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "",
        **parse_junit(junit),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command; returns 0, or 1 where ``make test`` failed (the record is written either way)."""
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for test_times_<label>.json")
    p.add_argument("--label", required=True, help="the record's name (letters, digits, '-')")
    p.add_argument("--rev", default="HEAD", help="the commit to clone and test (default: HEAD)")
    args = p.parse_args(argv)
    if not args.label.replace("-", "").isalnum():
        p.error(f"--label {args.label!r}: use letters, digits and '-'")
    with tempfile.TemporaryDirectory(prefix="test-times-") as work:
        record = measure(args.rev, args.label, Path(work))
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"test_times_{args.label}.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"{PROG}: {record['summary_line']}; install {record['install_s']:.0f} s, make test "
          f"{record['make_test_s']:.0f} s; wrote {path}")  # fmt: skip
    return 1 if record["make_test_rc"] else 0


if __name__ == "__main__":
    sys.exit(main())
