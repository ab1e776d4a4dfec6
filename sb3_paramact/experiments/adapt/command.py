"""``sb3-paramact adapt``: change a trained model's actuators and measure how each actor variant adapts.

For each variant (ParamTanh, classic) and seed: train a model with the registry's settings (or take one
given with ``--model``), then measure the deterministic test reward

- before the change (the unchanged env) and right after it (the changed env, same weights);
- while adapting on the changed env, every ``--eval-every`` steps up to ``--adapt-steps``, with
  (a) head-only fine-tuning (:func:`sb3_paramact.heads.freezing.freeze_trunk`: the head and the critic train),
  (b) full fine-tuning (everything trains) and (c) no adaptation (the unchanged weights; its reward is
  the right-after reward at every step, as the test episodes are deterministic).

Both fine-tuning arms start from the same saved weights and optimizer state, with a fresh replay buffer
(the old transitions were produced by the old actuators), the same exploration noise, the same
``--adapt-learning-starts`` and the same seed. Test episodes use the same seeds everywhere: ``compare``'s
test seeds, disjoint from the episodes that chose a grid's best checkpoint (``--models-from``).

``--adapt-learning-rate`` and ``--critic-warmup`` set the fine-tuning recipe; ``--control`` adds control arms,
the same recipe on the unchanged actuator; ``--test-episodes`` measures on ``adapt``'s own episodes, disjoint
from every episode of the ``--models-from`` grid. With any of them the summary is paired
(:mod:`~sb3_paramact.experiments.adapt.analysis`) and judges the declared contrast
(:mod:`~sb3_paramact.experiments.adapt.claims`).

Outputs in ``--out``: ``results.csv`` (one row per variant, seed, arm and adaptation step), ``summary.md``
(the table printed at the end), ``adapt.png``, ``config.json``, ``models/`` (the pre-trained models) and
``records/`` (one checksummed JSON record per finished pre-training and cell, with the full configuration,
library versions and machine). The cells run on the same backends as ``compare`` (``--workers``,
``--backend ray``). Running the same command again reuses every record that verifies and redoes damaged
ones; a kill at any point corrupts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from sb3_paramact.algorithms import BASE_ALGORITHMS
from sb3_paramact.common.arguments import CommandParser
from sb3_paramact.common.atomic import atomic_write_text
from sb3_paramact.common.extras import MissingExtraError, report_missing_extra, require_extra
from sb3_paramact.experiments.adapt.adapt_config import AdaptConfig
from sb3_paramact.experiments.adapt.cells import (
    CellTask,
    PretrainTask,
    execute_cell,
    execute_pretrain,
    model_path,
    open_store,
    set_aside_stale_cells,
)
from sb3_paramact.experiments.adapt.config import RESPONSE_OPTIONS, older_layout, resolve_config
from sb3_paramact.experiments.adapt.presets import PRESETS
from sb3_paramact.experiments.common.backends import (
    GRID_STOPS,
    GridResult,
    check_backend,
    interruptible,
    run_tasks,
    stop_message,
)
from sb3_paramact.experiments.common.locks import holding
from sb3_paramact.experiments.common.options import add_shared_options, check_out_dir
from sb3_paramact.experiments.common.records import check_folder_of, read_regular
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.zoo.settings import KNOWN_ALGOS

#: The algorithms ``adapt`` fine-tunes (CAPS forms are trained by ``compare``).
BASE_ALGOS: tuple[str, ...] = tuple(algo for algo in KNOWN_ALGOS if algo in BASE_ALGORITHMS)

DEFAULT_PRESET = "default"


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        allow_abbrev=False,
        prog="sb3-paramact adapt",
        description=(
            "Change the actuators of a trained DDPG, TD3, SAC, TQC or CrossQ model (e.g. --gain 0.5) and measure the "
            "test reward before, right after, and while adapting by head-only fine-tuning, full fine-tuning or not at "
            "all."
        ),
        epilog="presets: " + "; ".join(f"{name}: {preset.description}" for name, preset in PRESETS.items()),
    )
    add_shared_options(parser, BASE_ALGOS, list(PRESETS), list(HEAD_VARIANTS))
    parser.set_defaults(preset=DEFAULT_PRESET)
    parser.add_argument("--env", default="Pendulum-v1", help="environment id (default Pendulum-v1)")
    parser.add_argument(
        "--model",
        nargs="+",
        type=Path,
        help="trained model file(s) of --algo and --env, at most one per variant (inferred from the policy "
        "class); default: train one per variant and seed with the registry's settings. Loading a model runs "
        "code stored in it: give only files you trust",
    )
    parser.add_argument(
        "--models-from",
        type=Path,
        help="a compare output folder: adapt the best model of each of its finished runs of --algo on --env, "
        "one per variant and seed (default seeds: those with a run of every variant; --seeds picks among "
        "them). Loading a model runs code stored in it: give only folders you trust",
    )
    parser.add_argument("--adapt-steps", type=_int_at_least("--adapt-steps", 1), help="env steps of adaptation")
    parser.add_argument("--eval-every", type=_int_at_least("--eval-every", 1), help="steps between evaluations")
    parser.add_argument(
        "--adapt-learning-starts",
        type=_int_at_least("--adapt-learning-starts", 0),
        help="steps collected before fine-tuning updates begin",
    )
    recipe = parser.add_argument_group(
        "fine-tuning recipe and design", "defaults: the preset's (none of them for default and quick)"
    )
    recipe.add_argument(
        "--adapt-learning-rate",
        type=_positive_float("--adapt-learning-rate"),
        help="learning rate of the actor and critic (and SAC's entropy coefficient) while adapting; "
        "default: the model's own",
    )
    recipe.add_argument(
        "--critic-warmup",
        type=_int_at_least("--critic-warmup", 0),
        help="first adaptation steps in which the actor is held and only the critic learns from the new "
        "actuator's data (0: none); must exceed --adapt-learning-starts",
    )
    recipe.add_argument(
        "--test-episodes",
        type=_int_at_least("--test-episodes", 1),
        help="fresh test episodes per evaluation, on reset seeds disjoint from every compare grid's selection "
        "and test episodes (instead of --eval-episodes of compare's test episodes); the report is then paired",
    )
    recipe.add_argument(
        "--control",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also run each fine-tuning arm's recipe with the actuator unchanged (control_head_only, "
        "control_full): does the recipe alone keep the reward?",
    )
    group = parser.add_argument_group(
        "actuator change",
        "one number for all actuators or a comma list, one per actuator (see ActuatorResponseWrapper)",
    )
    for name in RESPONSE_OPTIONS:
        group.add_argument("--" + name.replace("_", "-"), help=_RESPONSE_HELP[name])
    return parser


_RESPONSE_HELP = {
    "gain": "gain about the reference, e.g. 0.5,1,1,1",
    "bias": "offset in env units",
    "deadzone": "half-width of the dead band in env units",
    "saturation": "largest deviation from the reference in env units",
    "time_constant": "first-order lag time constant in steps",
}


def _int_at_least(name: str, minimum: int) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {minimum}, got {value}")
        return value

    return parse


def _positive_float(name: str) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
        return value

    return parse


def _without_locations(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with each given model's path blanked and ``--models-from``'s models left out: a checkout or
    clone elsewhere holds the same models, and a configuration of the older layout names them by absolute path
    (and every seed the folder held then) instead of by ``file`` and ``sha256``.

    Which models are adapted follows from ``variants`` and ``seeds``, compared here; what a model file holds is
    checked per cell (its ``model_sha256``).
    """
    blank = dict(config)
    blank["models"] = dict.fromkeys(config.get("models", {}), "")
    blank["grid_models"] = "--models-from" if "grid_models" in config else None
    return blank


def check_resumable(config: AdaptConfig, out: Path) -> None:
    """Write ``config.json``, or check that the folder holds the same configuration.

    The models' paths may differ (the folder was cloned or moved, or its ``config.json`` is of the older layout
    that names ``--models-from``'s models by absolute path); ``config.json`` then records the new ones.

    :raises ValueError: if ``out`` holds results of a different configuration
    """
    path = out / "config.json"
    text = json.dumps(config.to_dict(), indent=1, sort_keys=True, default=str)  # a class in policy_kwargs: its name
    current = json.loads(text)
    if path.exists():
        try:
            previous = json.loads(read_regular(path).decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} cannot be read ({error}); use another --out") from None
        if previous == current:
            return
        old, new = _without_locations(previous), _without_locations(current)
        if old != new:
            changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise ValueError(
                f"{out} holds results of a different configuration (differs in {changed}); use another --out"
            )
        if older_layout(previous):
            print(
                f"[adapt] {path} is of the older layout, which names --models-from's models by absolute path: "
                f"rewritten naming them relative to --models-from with their checksums; its records are kept",
                file=sys.stderr,
            )
    atomic_write_text(path, text + "\n")


def _model_name(config: AdaptConfig, variant: str, seed: int, source: Path) -> str:
    """How a cell's record names its model: relative to ``--models-from`` or to ``--out``, or ``--model``'s path."""
    entry = (config.grid_models or {}).get(variant, {}).get(str(seed))
    if isinstance(entry, dict):
        return str(entry["file"])
    if not config.models.get(variant):
        return model_path(variant, seed)
    return str(source)


def run_experiment(
    config: AdaptConfig,
    out: Path,
    workers: int,
    backend: str,
    ray_address: str | None,
    models_from: Path | None = None,
) -> int:
    """Pre-train (where needed), run every cell, then write the CSV, the table and the plot; the exit code.

    :param models_from: The ``--models-from`` folder, in which ``config.grid_models`` names its models
    """
    from sb3_paramact.experiments.adapt.report import plot_curves, result_rows, summary_table, write_csv

    store = open_store(out)
    common: dict[str, Any] = {"workers": workers, "backend": backend, "ray_address": ray_address, "label": "adapt"}
    pretrain = [
        PretrainTask(config, variant, seed)
        for variant in config.variants
        for seed in config.seeds
        if config.given_model(variant, seed, models_from) is None
    ]
    failed = run_tasks(pretrain, execute_pretrain, store, **common).failed
    cells = []
    for variant in config.variants:
        for seed in config.seeds:
            given = config.given_model(variant, seed, models_from)
            source = Path(given) if given else out / model_path(variant, seed)
            if not given and f"pretrain__{variant}__seed{seed}" in failed:
                continue
            cells += [
                CellTask(config, variant, seed, arm, source.read_bytes(), _model_name(config, variant, seed, source))
                for arm in config.cell_arms
            ]
    set_aside_stale_cells(cells, store, sys.stderr)
    result: GridResult = run_tasks(cells, execute_cell, store, **common)
    failed.update(result.failed)
    for run_id, trace in failed.items():
        print(f"[adapt] FAILED {run_id}:\n{trace}", file=sys.stderr)
    if failed:
        return 1
    rows = result_rows(config, store)
    table = summary_table(config, rows, store.records())
    # Another process on the same folder may be writing these files too: one set at a time.
    with holding(out / ".report.lock"):
        write_csv(out / "results.csv", rows)
        atomic_write_text(out / "summary.md", table + "\n")
        plot_curves(config, rows, out / "adapt.png")
    print(table)
    print(f"results in {out}: results.csv, summary.md, adapt.png")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``sb3-paramact adapt``; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        # scipy and matplotlib, for the report and its figures
        require_extra("experiments", ("sb3_paramact.experiments.stats", "matplotlib.figure"), "this command")
    except MissingExtraError as error:
        return report_missing_extra(parser.prog, error)
    try:
        config = resolve_config(args)
        check_folder_of(args.out or Path("results") / f"adapt-{args.preset}", "adapt")
        out = check_out_dir(args.out or Path("results") / f"adapt-{args.preset}")
        check_backend(args.backend, args.ray_address)
        check_resumable(config, out)
    except MissingExtraError as error:  # an env's own package (Box2D), found while --env is checked
        return report_missing_extra(parser.prog, error)
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    try:
        with interruptible():
            workers = args.workers or os.cpu_count() or 1
            return run_experiment(config, out, workers, args.backend, args.ray_address, args.models_from)
    except GRID_STOPS as error:
        line, code = stop_message("adapt", error)
        print(line, file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
