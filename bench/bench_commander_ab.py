"""The commander tick of two source trees, interleaved on the same machine: A/B ratio.

On a shared machine the load changes from minute to minute, so a "before" measured
now and an "after" measured later are not comparable. This runs
``bench/bench_commander.py`` of tree A (e.g. an export of the commit before a change)
and of tree B (default: this checkout) alternately, ``--rounds`` times each, and
prints each run's tick median and p99 (wall and CPU time of the thread, and the wall
time of the ticks that follow an observation frame), the pooled
medians of those and the ratios A/B, with the load average before and after.

    git archive <commit> | tar -x -C /tmp/base
    .venv/bin/python bench/bench_commander_ab.py /tmp/base [--rounds 3] [--ticks 2000]
    .venv/bin/python bench/bench_commander_ab.py /tmp/base --this-bench --cold 300
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
_LINE = re.compile(r"median\s+([\d.]+) ms\s+p99\s+([\d.]+) ms")


def _load() -> str:
    return Path("/proc/loadavg").read_text().split(" ", 3)[:3].__str__()


def run(tree: Path, ticks: int, cold: int = 0, script: Path | None = None) -> dict[str, float]:
    """One bench run of ``tree``: tick wall and CPU median and p99 (ms). ``script``: this
    checkout's bench_commander.py run on ``tree``'s code (for options an older bench lacks)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    bench = script if script is not None else tree / "bench" / "bench_commander.py"
    cmd = [sys.executable, str(bench), "--ticks", str(ticks)]
    if cold:
        cmd += ["--cold", str(cold)]
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=True).stdout
    lines = out.splitlines()
    wall = _LINE.search(next(x for x in lines if x.startswith("tick:")))
    cpu = _LINE.search(next(x for x in lines if "CPU time of the thread" in x))
    after = _LINE.search(next(x for x in lines if "tick after a frame" in x))
    cold_line = next((x for x in lines if "tick after 9 ms asleep" in x), None)
    if cold_line is not None:
        c = _LINE.search(cold_line)
        extra = {"cold_median": float(c[1]), "cold_p99": float(c[2])}
    else:
        extra = {}
    scan_line = next((x for x in lines if x.startswith("scan of ")), None)
    if scan_line is not None:  # the lockstep point scan's path (bench_commander.scan_path)
        c = _LINE.search(scan_line)
        extra |= {"scan_median": float(c[1]), "scan_p99": float(c[2])}
    return extra | {
        "median": float(wall[1]), "p99": float(wall[2]),
        "cpu_median": float(cpu[1]), "cpu_p99": float(cpu[2]),
        "after_median": float(after[1]), "after_p99": float(after[2]),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("a", type=Path, help="tree A (before)")
    ap.add_argument("b", type=Path, nargs="?", default=HERE, help="tree B (after)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--cold", type=int, default=0, help="also N ticks after 9 ms asleep")
    ap.add_argument(
        "--this-bench", action="store_true",
        help="run this checkout's bench_commander.py on both trees (A's may lack --cold)",
    )  # fmt: skip
    args = ap.parse_args()
    script = Path(__file__).resolve().parent / "bench_commander.py" if args.this_bench else None
    print(f"load before {_load()}")
    res: dict[str, list[dict[str, float]]] = {"A": [], "B": []}
    for k in range(args.rounds):
        for name, tree in (("A", args.a), ("B", args.b)):
            r = run(tree.resolve(), args.ticks, args.cold, script)
            res[name].append(r)
            print(
                f"round {k + 1} {name}: tick median {r['median']:.3f} p99 {r['p99']:.3f} ms; "
                f"CPU median {r['cpu_median']:.3f} p99 {r['cpu_p99']:.3f} ms; after a frame "
                f"{r['after_median']:.3f} / {r['after_p99']:.3f} ms"
                + (f"; cold {r['cold_median']:.3f} / {r['cold_p99']:.3f} ms" if args.cold else "")
                + (
                    f"; scan {r['scan_median']:.3f} / {r['scan_p99']:.3f} ms"
                    if "scan_median" in r
                    else ""
                )
                + f"  load {_load()}",
                flush=True,
            )
    keys = ["median", "p99", "cpu_median", "cpu_p99", "after_median", "after_p99"]
    if all("scan_median" in r for r in res["A"] + res["B"]):
        keys += ["scan_median", "scan_p99"]
    for key in keys + (["cold_median", "cold_p99"] if args.cold else []):
        a = statistics.median(r[key] for r in res["A"])
        b = statistics.median(r[key] for r in res["B"])
        print(f"{key:<11} A {a:7.3f} ms   B {b:7.3f} ms   A/B {a / b:5.2f}x")
    print(f"load after {_load()}")


if __name__ == "__main__":
    main()
