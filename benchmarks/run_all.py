"""Run every benchmark (benchmarks/bench_*.py) in its own process and print its figures.

Usage: python benchmarks/run_all.py [--quick] [--soak] [NAME ...]

--soak also runs the recording soak (bench_record.py --soak: 10 minutes at real rates with
injected faults; 1 minute with --quick) after the others.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    soak = "--soak" in argv
    unknown = [a for a in argv if a.startswith("-") and a not in ("--quick", "--soak")]
    if unknown:
        print(f"run_all: unknown option {unknown[0]} (--quick, --soak)", file=sys.stderr)
        return 2
    names = [a for a in argv if not a.startswith("-")]
    failed = []
    for path in sorted(HERE.glob("bench_*.py")):
        if names and not any(n in path.stem for n in names):
            continue
        print(f"=== {path.stem} ===", flush=True)
        t = time.monotonic()
        cmd = [sys.executable, str(path)] + (["--quick"] if quick else [])
        rc = subprocess.call(cmd, cwd=HERE.parent)
        print(f"--- {path.stem}: {'ok' if rc == 0 else f'FAILED rc={rc}'} "
              f"({time.monotonic() - t:.1f} s)\n", flush=True)
        if rc:
            failed.append(path.stem)
    if soak:
        print("=== bench_record --soak ===", flush=True)
        t = time.monotonic()
        cmd = [sys.executable, str(HERE / "bench_record.py"), "--soak", "--minutes",
               "1" if quick else "10"]
        rc = subprocess.call(cmd, cwd=HERE.parent)
        print(f"--- bench_record --soak: {'ok' if rc == 0 else f'FAILED rc={rc}'} "
              f"({time.monotonic() - t:.1f} s)\n", flush=True)
        if rc:
            failed.append("bench_record --soak")
    if failed:
        print("failed:", ", ".join(failed))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
