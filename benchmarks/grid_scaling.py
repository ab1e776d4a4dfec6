"""Wall time of the same small ``compare`` grid with ``--workers 1`` and ``--workers 2``, and of the quick preset.

Each grid runs in a fresh output folder (nothing is reused). The speed-up is time(1) / time(2); on a
2-core machine the target is at least 1.7x. ``--quick`` also runs ``sb3-paramact compare --preset quick``
end to end (training, test protocol, report and figures; about 10 minutes) and records its wall time.

    python benchmarks/grid_scaling.py
    python benchmarks/grid_scaling.py --quick
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

GRID = [
    "--seeds", "3",
    "--n-timesteps", "3000",
    "--set", "learning_starts=500",
    "--set", "policy_kwargs={net_arch: [64, 64]}",
    "--trials", "2",
    "--episodes", "5",
    "--eval-freq", "1000",
]  # fmt: skip


def run(args: list[str]) -> float:
    """Seconds taken by ``sb3-paramact compare ARGS`` in a fresh output folder."""
    with tempfile.TemporaryDirectory(prefix="grid-scaling-") as out:
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "sb3_paramact.compare", *args, "--out", out],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="also time the quick preset end to end")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores; load average before: {os.getloadavg()}")
    print("grid: 3 seeds x 2 variants, Pendulum-v1, DDPG, 3000 steps, net_arch=[64, 64], 2 x 5 test episodes")
    one = run([*GRID, "--workers", "1"])
    two = run([*GRID, "--workers", "2"])
    print(f"--workers 1: {one:.1f} s; --workers 2: {two:.1f} s; speed-up {one / two:.2f}x (target >= 1.7x)")
    if args.quick:
        quick = run(["--preset", "quick"])
        print(f"sb3-paramact compare --preset quick: {quick:.0f} s ({quick / 60:.1f} min; target <= 15 min)")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
