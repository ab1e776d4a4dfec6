"""Gradient steps per second of MlpPolicy, ClassicTanhPolicy and ParamTanhPolicy, side by side.

Rows for DDPG, TD3, SAC, TQC and CrossQ (TQC and CrossQ with sb3-contrib installed). SAC, TQC and CrossQ
have the stochastic heads (``sb3_paramact.heads.stochastic``) and only the Mlp, Mlp A/A, Classic and ParamTanh
variants (the plain, floor and baseline variants are deterministic heads; their cells read n/a).

The "plain" variants are the same policies with the heads of ``tests.oracle`` (separate
``nn.Linear`` layers, ordinary autograd: the implementation before the fusion), to show what it saves.
"Floor" is the least any learned head can cost: a ``ParamTanhPolicy`` whose head is ``tanh(scale * x)``,
one parameter tensor of ``n`` numbers and one extra op (Adam and the soft update still loop over the
tensor). ``--baseline-layers FILE`` adds the heads of another version of ``sb3_paramact/heads/layers.py``
(``sb3_paramact/layers.py`` before the layout by concern; for example ``git show REV:sb3_paramact/layers.py >
old.py``) as "ParamTanh base" and "Classic base", to show a change before and after in one run:
``git show 633e957:sb3_paramact/layers.py`` is the packed layout 1 that the ``nn.Linear`` layout 2 replaced.
``--foreach`` gives every variant, MlpPolicy included, the multi-tensor Adam
(``optimizer_kwargs=dict(foreach=True)``; SB3's default on CPU is the per-tensor loop).

For each algorithm x environment x network cell, every variant is a model with the same seed whose
replay buffer is first filled by ``learn(fill)`` (random actions, no training); then each repeat times
``model.train(gradient_steps)`` for every variant in turn, the order alternating between repeats. The
figure of a variant is its best (minimum-time) repeat; the ratios divide it by MlpPolicy's. The paired
ratios in brackets are the median over repeats of the ratio within each repeat (where the variants ran
back to back, so slow drifts of the machine cancel). A second,
identical MlpPolicy ("Mlp A/A") is the noise control: when its ratio is more than 2 % from 1 the cell is
marked "too noisy". One torch thread throughout.

    python benchmarks/throughput.py                       # the full table (a few minutes)
    python benchmarks/throughput.py --algos td3 --envs Pendulum-v1 --nets 64,64 --repeats 15
    git show 633e957:sb3_paramact/layers.py > /tmp/old_layers.py
    python benchmarks/throughput.py --nets 64,64 --baseline-layers /tmp/old_layers.py
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_paramact.heads.policy import HeadPolicyMixin
from sb3_paramact.td3.policies import ClassicTanhPolicy, ParamTanhPolicy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout: the tests' plain heads
from tests.oracle import PlainClassicTanh, PlainParamTanh


def with_head(policy_class: type[HeadPolicyMixin], make_head: Callable[[Any], th.nn.Module], name: str) -> type:
    """``policy_class`` whose actor (and target) swaps its head for ``make_head(actor)`` once built."""
    base_actor = policy_class.actor_class

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        base_actor.__init__(self, *args, **kwargs)
        self.head = make_head(self)

    actor_class = type(f"{name}Actor", (base_actor,), {"__init__": __init__})
    return type(f"{name}Policy", (policy_class,), {"actor_class": actor_class})


class FloorHead(th.nn.Module):
    """``tanh(scale * x)``: one parameter tensor and one op more than MlpPolicy's ``tanh(x)``."""

    def __init__(self, num_actuators: int) -> None:
        super().__init__()
        self.scale = th.nn.Parameter(th.ones(num_actuators))

    def forward(self, x: th.Tensor, branch_input: th.Tensor | None = None) -> th.Tensor:
        return th.tanh(x * self.scale)


PlainParamTanhPolicy = with_head(ParamTanhPolicy, lambda actor: PlainParamTanh(actor.head), "PlainParamTanh")
PlainClassicTanhPolicy = with_head(ClassicTanhPolicy, lambda actor: PlainClassicTanh(actor.head), "PlainClassicTanh")
FloorPolicy = with_head(ParamTanhPolicy, lambda actor: FloorHead(actor.num_actuators), "Floor")


def baseline_policies(path: str) -> dict[str, type]:
    """Policies whose heads come from the ``ParamTanh`` and ``ClassicTanh`` of another ``layers.py``."""
    spec = importlib.util.spec_from_file_location("baseline_layers", path)
    if spec is None or spec.loader is None:
        raise ValueError(f"--baseline-layers must be a Python file, got {path!r}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    def copied(head: th.nn.Module, current: th.nn.Module) -> th.nn.Module:
        # another layout that cannot read this one keeps its own values: a step's cost does not depend on them
        with contextlib.suppress(RuntimeError):
            head.load_state_dict(current.state_dict())
        return head

    return {
        "Classic base": with_head(
            ClassicTanhPolicy, lambda actor: copied(module.ClassicTanh(actor.num_actuators), actor.head), "BaseClassic"
        ),
        "ParamTanh base": with_head(
            ParamTanhPolicy,
            lambda actor: copied(
                module.ParamTanh(actor.num_actuators, k_range=actor.k_range, k_init=actor.k_init), actor.head
            ),
            "BaseParamTanh",
        ),
    }


ALGOS: dict[str, type[BaseAlgorithm]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}
if importlib.util.find_spec("sb3_contrib") is not None:
    from sb3_contrib import TQC, CrossQ

    ALGOS["tqc"] = TQC
    ALGOS["crossq"] = CrossQ
#: The variants every algorithm has (the policy names are registered on each); the others are TD3/DDPG heads.
COMMON_VARIANTS = ("Mlp", "Mlp A/A", "Classic", "ParamTanh")
VARIANTS: dict[str, Any] = {
    "Mlp": "MlpPolicy",
    "Mlp A/A": "MlpPolicy",
    "Classic": "ClassicTanhPolicy",
    "ParamTanh": "ParamTanhPolicy",
    "Classic plain": PlainClassicTanhPolicy,
    "ParamTanh plain": PlainParamTanhPolicy,
    "Floor": FloorPolicy,
}
NOISE_LIMIT = 0.02


@dataclass
class Cell:
    """One algorithm x environment x network."""

    algo: str
    env_id: str
    net_arch: list[int]


def build(cell: Cell, policy: Any, fill: int, seed: int, foreach: bool = False) -> BaseAlgorithm:
    """A model with a replay buffer holding ``fill`` random transitions and no training done yet."""
    policy_kwargs: dict[str, Any] = dict(net_arch=cell.net_arch)
    if foreach:
        policy_kwargs["optimizer_kwargs"] = dict(foreach=True)
    model = ALGOS[cell.algo](
        policy, cell.env_id, policy_kwargs=policy_kwargs, learning_starts=fill, seed=seed, device="cpu"
    )
    model.learn(fill)
    return model


def time_train(model: BaseAlgorithm, gradient_steps: int) -> float:
    """Seconds taken by ``gradient_steps`` gradient steps (batch 256) on the filled buffer."""
    start = time.perf_counter()
    model.train(gradient_steps=gradient_steps, batch_size=256)  # type: ignore[attr-defined]
    return time.perf_counter() - start


def state_bytes(model: BaseAlgorithm) -> int:
    """Bytes of the policy's parameters and its optimizers' state (the memory a variant adds)."""
    total = sum(t.numel() * t.element_size() for t in model.policy.state_dict().values())
    for optimizer in (model.actor.optimizer, model.critic.optimizer):  # type: ignore[attr-defined]
        for state in optimizer.state.values():
            total += sum(v.numel() * v.element_size() for v in state.values() if isinstance(v, th.Tensor))
    return total


def measure(
    cell: Cell, variants: dict[str, Any], repeats: int, gradient_steps: int, fill: int, seed: int, foreach: bool
) -> dict[str, dict[str, float]]:
    models = {name: build(cell, policy, fill, seed, foreach) for name, policy in variants.items()}
    names = list(models)
    for model in models.values():  # warm-up: first calls allocate and fill caches
        time_train(model, 10)
    times: dict[str, list[float]] = {name: [] for name in names}
    for repeat in range(repeats):
        order = names if repeat % 2 == 0 else names[::-1]
        for name in order:
            times[name].append(time_train(models[name], gradient_steps))
    return {
        name: {
            "best_steps_per_s": gradient_steps / min(times[name]),
            "median_steps_per_s": gradient_steps / statistics.median(times[name]),
            "paired_ratio": statistics.median(mlp / own for mlp, own in zip(times["Mlp"], times[name], strict=True)),
            "state_mib": state_bytes(models[name]) / 2**20,
        }
        for name in names
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=sorted(ALGOS))
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "LunarLanderContinuous-v3"])
    parser.add_argument("--nets", nargs="+", default=["64,64", "400,300"], help="comma-separated hidden sizes")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--gradient-steps", type=int, default=200)
    parser.add_argument("--fill", type=int, default=1000, help="random transitions in the buffer")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline-layers", metavar="FILE", help="another layers.py whose heads to add")
    parser.add_argument("--foreach", action="store_true", help="multi-tensor Adam for every variant")
    args = parser.parse_args()
    th.set_num_threads(1)
    variants = dict(VARIANTS)
    if args.baseline_layers:
        variants.update(baseline_policies(args.baseline_layers))

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}, "
          f"1 torch thread; load average before: {os.getloadavg()}")  # fmt: skip
    print(f"{args.repeats} repeats x {args.gradient_steps} gradient steps per variant, order alternating; "
          "steps/s of the best repeat (median in brackets); ratio = best / best of Mlp; "
          f"Adam: {'foreach' if args.foreach else 'SB3 default (per-tensor loop on CPU)'}")  # fmt: skip
    ratio_names = [n for n in variants if n != "Mlp"]
    print(f"{'algo':5} {'env':26} {'net':8} " + " ".join(f"{n:>17}" for n in variants)
          + " | ratios to Mlp, best (paired): " + ", ".join(ratio_names))  # fmt: skip
    worst = {name: 1.0 for name in ratio_names}
    worst_paired = dict(worst)
    quiet_cells = 0
    for algo in args.algos:
        for env_id in args.envs:
            for net in args.nets:
                cell = Cell(algo, env_id, [int(x) for x in net.split(",")])
                own = variants if algo in ("ddpg", "td3") else {n: variants[n] for n in COMMON_VARIANTS}
                result = measure(cell, own, args.repeats, args.gradient_steps, args.fill, args.seed, args.foreach)
                base = result["Mlp"]["best_steps_per_s"]
                ratios = {name: result[name]["best_steps_per_s"] / base for name in own}
                paired = {name: result[name]["paired_ratio"] for name in own}
                noisy = max(abs(ratios["Mlp A/A"] - 1), abs(paired["Mlp A/A"] - 1)) > NOISE_LIMIT
                cells = " ".join(
                    f"{result[n]['best_steps_per_s']:7.1f} ({result[n]['median_steps_per_s']:6.1f})"
                    if n in own
                    else f"{'n/a':>16}"
                    for n in variants
                )
                flag = "  too noisy" if noisy else ""
                shown = " ".join(f"{ratios[n]:.3f} ({paired[n]:.3f})" if n in own else "n/a" for n in ratio_names)
                print(f"{algo:5} {env_id:26} {net:8} {cells} | {shown}{flag}", flush=True)
                if not noisy:
                    quiet_cells += 1
                    worst = {k: min(worst[k], ratios[k]) if k in own else worst[k] for k in worst}
                    worst_paired = {k: min(worst_paired[k], paired[k]) if k in own else worst_paired[k] for k in worst}
    print(
        "state (params + Adam) MiB of the last cell: "
        + ", ".join(f"{n} {v['state_mib']:.2f}" for n, v in result.items())
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak:.0f} MiB; load average after: {os.getloadavg()}")
    if quiet_cells == 0:
        print("every cell was too noisy: no worst ratio; rerun on a quieter machine or with more --repeats")
        return
    shown = ", ".join(f"{n} {worst[n]:.3f} ({worst_paired[n]:.3f})" for n in ratio_names)
    print(f"worst ratio to Mlp, best (paired), over the {quiet_cells} cells that were not too noisy "
          f"(target >= 0.97 for Classic and ParamTanh): {shown}")  # fmt: skip


if __name__ == "__main__":
    main()
