"""Record the golden traces into tests/data/golden_<name>.npz.

    PYTHONPATH=. python tests/record_golden.py [--force] [NAME ...]

The traces pin the behaviour of the numpy tick as it was before the kernel rewrite, so record
them only from that code: existing files are kept unless ``--force`` is given.
"""

from __future__ import annotations

import argparse
import sys
import time

import golden

import firmware


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "names", nargs="*", help=f"scenarios (default: all of {list(golden.SCENARIOS)})"
    )
    parser.add_argument("--force", action="store_true", help="overwrite existing traces")
    args = parser.parse_args(argv)
    names = args.names or list(golden.SCENARIOS)
    unknown = [n for n in names if n not in golden.SCENARIOS]
    if unknown:
        parser.error(f"unknown scenarios {unknown}")
    print(f"recording with {firmware.__file__}")
    existing = [n for n in names if golden.golden_path(n).exists()]
    if existing and not args.force:
        print(f"refusing to overwrite {existing} (use --force)", file=sys.stderr)
        return 1
    for name in names:
        t0 = time.perf_counter()
        rec = golden.run_scenario(name)
        golden.check_expectations(name, rec)
        path = golden.save(name, rec)
        print(
            f"{name:9s} {len(rec['state']):5d} ticks {len(rec['can_tick']):5d} frames "
            f"{path.stat().st_size / 1024:7.1f} KiB  {time.perf_counter() - t0:5.2f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
