"""The stacked update with the C library's allocator as it is and with freed memory kept (``tune_allocator``).

The setting is process-wide and cannot be undone, so each measurement runs in a fresh process: the two settings
alternate, ``--repeats`` times each, and the medians are compared. Each process builds N seeds' models (DDPG,
ParamTanh head, batch 256), fills their buffers with random steps, then times ``StackedTD3.train`` (one gradient
step for all N seeds: sampling, update, the weights back into the models) and counts the minor page faults.

    python benchmarks/stacked_allocator.py                       # N = 5 on Pendulum-v1, N = 16 on LunarLander
    python benchmarks/stacked_allocator.py --cases 16:LunarLanderContinuous-v3 --net 400,300 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys

from sb3_paramact.stacked.allocator import on_glibc

#: What one process runs: argv is N, env id, net, tune (0/1), updates; prints {"ms": ..., "faults": ...}.
PROBE = """
import json, resource, sys, time
import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG
from stable_baselines3.common.noise import NormalActionNoise
import sb3_paramact
from sb3_paramact.stacked import StackedEngine, StackedTD3
from sb3_paramact.stacked.allocator import keep_freed_memory

th.set_num_threads(1)
n, env_id, net, tune, updates = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4] == "1", int(sys.argv[5])
if tune:
    assert keep_freed_memory(), "not glibc"
actions = gym.make(env_id).action_space.shape[0]
def make(seed):
    noise = NormalActionNoise(np.zeros(actions), np.full(actions, 0.25))
    return DDPG("ParamTanhPolicy", env_id, seed=seed, learning_starts=10**9, batch_size=256, action_noise=noise,
                policy_kwargs={"net_arch": [int(s) for s in net.split(",")]})
engine = StackedEngine.build(make, range(n), tune_allocator=False)
engine.learn(400)
group = StackedTD3(engine.models, engine.streams)
for _ in range(5):
    group.train(1, 256)
faults, start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.perf_counter()
for _ in range(updates):
    group.train(1, 256)
seconds = time.perf_counter() - start
print(json.dumps({"ms": seconds / updates * 1e3,
                  "faults": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / updates}))
"""


def _measure(n: int, env_id: str, net: str, tune: bool, updates: int) -> dict[str, float]:
    command = [sys.executable, "-c", PROBE, str(n), env_id, net, "1" if tune else "0", str(updates)]
    out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])  # type: ignore[no-any-return]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--cases",
        nargs="+",
        default=["5:Pendulum-v1", "16:LunarLanderContinuous-v3"],
        help="N:env pairs, e.g. 16:LunarLanderContinuous-v3",
    )
    parser.add_argument("--net", default="64,64", help="hidden layer sizes")
    parser.add_argument("--updates", type=int, default=200, help="timed updates per process")
    parser.add_argument("--repeats", type=int, default=3, help="processes per setting and case")
    args = parser.parse_args()
    cases = []
    for case in args.cases:
        n_text, _, env_id = case.partition(":")
        if not n_text.isdigit() or int(n_text) < 1 or not env_id:
            parser.error(f"--cases takes N:env pairs with N >= 1, got {case!r}")
        cases.append((int(n_text), env_id))
    if not on_glibc():
        parser.exit(1, "the allocator setting is glibc's: nothing to compare on this system\n")
    machine = platform.processor() or platform.machine()
    print(f"{machine}, one thread; net {args.net}; ms and minor page faults per update, median of {args.repeats}")
    print(
        f"{'N':>3} {'env':<26} {'default ms':>10} {'kept ms':>8} {'ratio':>6} {'default faults':>14} "
        f"{'kept faults':>11}"
    )
    for n, env_id in cases:
        runs: dict[bool, list[dict[str, float]]] = {False: [], True: []}
        for _ in range(args.repeats):
            for tune in (False, True):  # alternating, so that a slower spell of the machine hits both alike
                runs[tune].append(_measure(n, env_id, args.net, tune, args.updates))
        ms = {tune: statistics.median(r["ms"] for r in runs[tune]) for tune in runs}
        faults = {tune: statistics.median(r["faults"] for r in runs[tune]) for tune in runs}
        print(
            f"{n:>3} {env_id:<26} {ms[False]:>10.2f} {ms[True]:>8.2f} {ms[False] / ms[True]:>6.2f} "
            f"{faults[False]:>14.1f} {faults[True]:>11.1f}"
        )


if __name__ == "__main__":
    main()
