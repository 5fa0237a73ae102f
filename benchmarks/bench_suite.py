"""The test suite's time from a fresh clone, before and after, side by side (prints only).

    python benchmarks/bench_suite.py [--before REV] [--after REV] [--runs 2]

Clones this repository's ``--before`` and ``--after`` revisions (default: ``HEAD~1`` and
``HEAD``) into fresh temporary directories, one after the other and alternating, ``--runs``
times each, and runs the README's test command in each (``python -m pytest -q``: cold numba
cache, as CI sees it). Printed per run: the revision, a reference figure of this machine's
speed at that moment (CPU seconds of a fixed pure-Python loop), the pytest time and its
summary line, and under it the tests that failed, if any.

Why alternate, and why the reference: on the project's shared 2-core machine the same loop
took 0.69 to 1.22 s of CPU within one hour, and the same suite 96 to 141 s with it; only
runs made side by side, at a similar reference figure, compare two revisions.

Each clone runs with ``PYTHONPATH`` set to it, so the suite, and the emulators and CLI
commands it starts in child processes, import the clone's code; the installed package is
left as it is (``.ci/run`` reinstalls it, this does not).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOOP = "import time\nt = time.process_time()\ns = 0\nfor i in range(10_000_000):\n    s += i\nprint(time.process_time() - t)"


def reference_s() -> float:
    """CPU seconds of a fixed pure-Python loop now (this machine's speed at the moment)."""
    out = subprocess.run([sys.executable, "-c", LOOP], capture_output=True, text=True, check=True)
    return float(out.stdout)


def suite(rev: str) -> tuple[float, str]:
    """(wall seconds, pytest's summary line and a line per failed test) of the suite on a
    fresh clone of ``rev``."""
    with tempfile.TemporaryDirectory(prefix="sandbot-suite-") as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
        subprocess.run(["git", "-C", str(clone), "checkout", "-q", rev], check=True)
        env = dict(os.environ, PYTHONPATH=str(clone))
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
            cwd=clone, env=env, capture_output=True, text=True,
        )  # fmt: skip
        wall = time.perf_counter() - t0
    out = proc.stdout.splitlines()
    lines = [ln for ln in out if re.search(r"\d+ (passed|failed)", ln)]
    failed = [ln.split(" - ")[0] for ln in out if ln.startswith(("FAILED ", "ERROR "))]
    summary = lines[-1] if lines else f"exit {proc.returncode}: no summary"
    return wall, "\n".join([summary, *(f"{'':33s}{f}" for f in failed)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="HEAD~1")
    ap.add_argument("--after", default="HEAD")
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args()
    if not 1 <= a.runs <= 20:
        ap.error(f"--runs must be in 1..20 (got {a.runs})")
    revs = {}
    for name in ("before", "after"):
        rev = getattr(a, name)
        got = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev],
                             capture_output=True, text=True)  # fmt: skip
        if got.returncode != 0:
            ap.error(f"--{name} {rev!r} is not a revision of {REPO}")
        revs[name] = got.stdout.strip()
    print(f"{'run':>3} {'which':6s} {'rev':9s} {'loop s':>6s} {'suite s':>7s}  summary")
    for k in range(a.runs):
        for name in ("before", "after"):
            ref = reference_s()
            wall, summary = suite(revs[name])
            print(f"{k + 1:3d} {name:6s} {revs[name]:9s} {ref:6.2f} {wall:7.1f}  {summary}",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
