"""Train DDPG with the parameterised head and ``ParamActivationCallback``, then read back what TensorBoard shows.

python examples/tensorboard_inspect.py                    # Pendulum-v1, 20000 steps, logs in ./tb_paramact
python examples/tensorboard_inspect.py --serve            # also start TensorBoard on the logs
tensorboard --logdir tb_paramact                          # or open them yourself
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import torch as th
from stable_baselines3 import DDPG
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.common.callbacks import ParamActivationCallback


@dataclass
class Settings:
    """The run to train and inspect."""

    env_id: str = "Pendulum-v1"
    """Environment (continuous actions)."""
    policy: str = "ParamTanhPolicy"
    """``ParamTanhPolicy``, or ``ClassicTanhPolicy`` to see the smoothness tags only."""
    steps: int = 20_000
    """Training steps."""
    log_dir: str = "tb_paramact"
    """TensorBoard log directory; the run goes to ``<log_dir>/<policy>_<n>``."""
    log_freq: int = 1000
    """Steps between two records of the learned k and x0."""
    figure_freq: int = 5000
    """Steps between two smoothness episodes and curve figures."""
    actuator_names: tuple[str, ...] = ("torque",)
    """One name per action dimension, used in the tags."""
    seed: int = 0
    """Seed of the model and environment."""
    serve: bool = False
    """Start TensorBoard on ``log_dir`` after training (blocks until interrupted)."""


def summarise(run_dir: Path) -> None:
    """Print the paramact tags of a run and their last values."""
    accumulator = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "histograms": 0, "images": 0})
    accumulator.Reload()
    tags = accumulator.Tags()
    print(f"TensorBoard run {run_dir}:")
    for tag in sorted(t for t in tags["scalars"] if t.startswith("paramact/")):
        last = accumulator.Scalars(tag)[-1]
        print(f"  scalar    {tag:<40} step {last.step:>7}  {last.value:.4g}")
    for tag in sorted(t for t in tags["histograms"] if t.startswith("paramact/")):
        print(f"  histogram {tag:<40} {len(accumulator.Histograms(tag))} records")
    for tag in sorted(t for t in tags["images"] if t.startswith("paramact/")):
        print(f"  image     {tag:<40} {len(accumulator.Images(tag))} records")


def main(argv: list[str] | None = None) -> Path:
    """Train, print the logged tags, optionally serve TensorBoard; return the run directory."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(Settings):
        flag = f"--{field.name.replace('_', '-')}"
        if field.type == "bool":
            parser.add_argument(flag, action="store_true")
        elif field.name == "actuator_names":
            parser.add_argument(flag, nargs="+", default=list(field.default))
        else:
            parser.add_argument(flag, type=int if field.type == "int" else str, default=field.default)
    arguments = vars(parser.parse_args(argv))
    settings = Settings(**{**arguments, "actuator_names": tuple(arguments["actuator_names"])})
    th.set_num_threads(1)

    model = DDPG(
        settings.policy,
        settings.env_id,
        policy_kwargs=dict(net_arch=[64, 64]),
        tensorboard_log=settings.log_dir,
        seed=settings.seed,
    )
    callback = ParamActivationCallback(
        log_freq=settings.log_freq,
        figure_freq=settings.figure_freq,
        actuator_names=list(settings.actuator_names),
    )
    model.learn(settings.steps, callback=callback, tb_log_name=settings.policy)
    run_dir = Path(model.logger.dir)
    summarise(run_dir)
    print(f"Open the logs with: tensorboard --logdir {settings.log_dir}")
    if settings.serve:
        from tensorboard import program

        board = program.TensorBoard()
        board.configure(argv=[None, "--logdir", settings.log_dir])
        print(f"TensorBoard at {board.launch()} (Ctrl+C to stop)")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return run_dir


if __name__ == "__main__":
    main()
