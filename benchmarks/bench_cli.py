"""CLI latency: a DP solve from the command line against starting Python with NumPy and SciPy.

``trajopt solve --seed 3`` (a 2 ms DP) is timed as a user feels it, a fresh process each time,
beside the baseline ``python -c "import numpy, scipy.sparse.csgraph"`` measured in the same
run, interleaved so that load on the machine hits both alike. Also: the wall of
``import trajopt`` alone, and which heavy backends a DP solve loaded (none is the point:
CasADi, CVXPY, Dask and Matplotlib load on first use).

Target: CLI DP solve <= 1.6x the baseline (median of the interleaved samples). The script
prints the numbers and whether the target is met; it asserts nothing about time.

    python benchmarks/bench_cli.py [--repeat 15] [--json out.json]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness
from harness import Comparison, Measurement

TARGET_RATIO = 1.6
HEAVY = ("cvxpy", "casadi", "dask", "distributed", "matplotlib")


def _wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        parents=[harness.common_parser("fresh processes of each command (15)")],
    )
    args = parser.parse_args(argv)
    repeat = args.repeat or (5 if args.quick else 15)
    py = sys.executable
    trajopt_cli = str(Path(py).with_name("trajopt"))
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "result.json")
        commands = {
            "baseline": [py, "-c", "import numpy, scipy.sparse.csgraph"],
            "import trajopt": [py, "-c", "import trajopt"],
            "trajopt solve --seed 3": [trajopt_cli, "solve", "--seed", "3", "--out", out],
        }
        for cmd in commands.values():  # warm the file system cache
            _wall(cmd)
        samples: dict[str, list[float]] = {k: [] for k in commands}
        for _ in range(repeat):  # interleaved: load on the machine hits every command alike
            for name, cmd in commands.items():
                samples[name].append(_wall(cmd))
    m = {k: Measurement.of(v) for k, v in samples.items()}
    probe = (
        "import sys, trajopt\n"
        "trajopt.solve(trajopt.make_scenario(seed=3), 'dp')\n"
        f"print([k for k in {HEAVY!r} if k in sys.modules])\n"
    )
    loaded = subprocess.run([py, "-c", probe], capture_output=True, text=True, check=True)
    print(f"{repeat} fresh processes of each command, interleaved:")
    for name, meas in m.items():
        print(f"  {name:26s} {harness.fmt_stats(meas)}")
    cmp = Comparison("CLI DP solve vs python + numpy + scipy", m["trajopt solve --seed 3"],
                     m["baseline"])  # fmt: skip
    print(cmp.line())
    met = cmp.ratio <= TARGET_RATIO
    print(f"target <= {TARGET_RATIO}x baseline: {'met' if met else 'NOT met'}")
    print(f"heavy backends loaded by a DP solve: {loaded.stdout.strip()}")
    harness.write_json(
        args.json,
        {
            "environment": harness.environment(),
            "measurements": m,
            "comparison": cmp,
            "target_ratio": TARGET_RATIO,
            "heavy_loaded": loaded.stdout.strip(),
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
