"""``sb3-paramact compare``: train actor variants side by side under the paper's protocol and report.

Example: ``sb3-paramact compare --preset quick --out results/quick``. Rerunning the same command reuses
every run whose record verifies, redoes damaged ones, and rewrites the report from all finished runs;
``--report-only`` rewrites the report without training anything.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from sb3_paramact.experiments.common.options import (
    add_shared_options,
    check_out_dir,
    parse_variants,
    positive_int,
)
from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.progress import summary_counts
from sb3_paramact.experiments.common.variants import DEFAULT_VARIANTS, VARIANTS
from sb3_paramact.experiments.compare.grid import build_grid
from sb3_paramact.experiments.compare.presets import PRESETS
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.extras import MissingExtraError, report_missing_extra, require_extra
from sb3_paramact.registry import KNOWN_ALGOS

DEFAULT_PRESET = "quick"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="sb3-paramact compare",
        description="Train the actor variants under the paper's protocol and report the paper's tables with "
        "confidence intervals, a Welch test and action smoothness.",
        epilog="presets: " + "; ".join(f"{name}: {preset.description}" for name, preset in PRESETS.items()),
    )
    add_shared_options(parser, KNOWN_ALGOS, list(PRESETS), list(VARIANTS))
    parser.set_defaults(preset=DEFAULT_PRESET)
    parser.add_argument("--envs", nargs="+", help="environments (default: the preset's)")
    parser.add_argument("--trials", type=positive_int("--trials"), help="test trials per best model")
    parser.add_argument("--episodes", type=positive_int("--episodes"), help="episodes per test trial")
    parser.add_argument("--eval-freq", type=positive_int("--eval-freq"), help="steps between checkpoint evaluations")
    parser.add_argument("--bootstrap-reps", type=positive_int("--bootstrap-reps"), default=2000)
    parser.add_argument(
        "--report-only", action="store_true", help="rewrite the report from the finished records; train nothing"
    )
    parser.add_argument(
        "--report-dir",
        type=Path,
        help="where the report, its tables and figures go (default: --out); records and runs stay in --out",
    )
    return parser


#: The preset fields that command-line options of the same name replace.
PRESET_OPTIONS: tuple[str, ...] = (
    "envs",
    "algo",
    "seeds",
    "n_timesteps",
    "trials",
    "episodes",
    "max_steps",
    "eval_freq",
    "eval_episodes",
)


def preset_from_args(args: argparse.Namespace) -> Preset:
    """The chosen preset with the command line's changes."""
    return PRESETS[args.preset].changed_by(args, PRESET_OPTIONS)


def grid_from_args(args: argparse.Namespace) -> tuple[Preset, list[RunSpec]]:
    """The preset with the command line's changes, and its runs; raises ValueError on bad input."""
    preset = preset_from_args(args)
    variants = parse_variants(args.variants, list(VARIANTS)) if args.variants else DEFAULT_VARIANTS
    return preset, build_grid(preset, variants, dict(args.overrides))


def _header(args: argparse.Namespace, preset: Preset, command: str, seconds: float) -> dict[str, Any]:
    return {
        "command": command,
        "preset": args.preset,
        "algo": preset.algo,
        "envs": ", ".join(preset.envs),
        "seeds per variant": len(preset.seeds),
        "test protocol": f"{preset.trials} trials x {preset.episodes} episodes, at most {preset.max_steps} steps",
        "overrides of the registry": {**preset.overrides, **dict(args.overrides)},
        **{
            f"overrides for {env}": preset.overrides_for(env, dict(args.overrides))
            for env in preset.envs
            if env in preset.env_overrides
        },
        "wall time of this invocation (s)": round(seconds, 1),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; returns 0 when every run finished, 1 if some failed, 2 on bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        preset, specs = grid_from_args(args)
        out_dir = check_out_dir(args.out or Path("results") / f"compare-{args.preset}")
        report_dir = check_out_dir(args.report_dir, "--report-dir") if args.report_dir else out_dir
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    try:
        require_extra("experiments", ("sb3_paramact.stats", "rliable.library"), "this command")
    except MissingExtraError as error:
        return report_missing_extra(parser.prog, error)
    if args.backend == "ray" and not args.report_only:
        try:
            import ray  # noqa: F401
        except ImportError:
            from sb3_paramact.experiments.common.backends import ray_missing_message

            parser.error(ray_missing_message())

    from sb3_paramact.experiments.common.backends import run_tasks
    from sb3_paramact.experiments.compare.report import write_report
    from sb3_paramact.experiments.compare.spec import open_store
    from sb3_paramact.experiments.compare.worker import CompareTask, execute_task, finished_line

    start = time.time()
    command = "sb3-paramact compare " + " ".join(sys.argv[1:] if argv is None else argv)
    store = open_store(out_dir)
    failed: dict[str, str] = {}
    if args.report_only:
        done = sum(store.is_done(spec.run_id) for spec in specs)
        counts = f"report only: {done} of {len(specs)} runs finished"
    else:
        result = run_tasks(
            [CompareTask(spec, command) for spec in specs],
            execute_task,
            store,
            label="compare",
            workers=args.workers or os.cpu_count() or 1,
            backend=args.backend,
            ray_address=args.ray_address,
            on_output=finished_line,
        )
        failed = result.failed
        counts = summary_counts(result.finished, result.skipped, list(result.failed))
    header = _header(args, preset, command, time.time() - start)
    report = write_report(out_dir, specs, header, args.bootstrap_reps, report_dir)
    print(f"[compare] {counts}; report: {report}", file=sys.stderr)
    for run_id, trace in failed.items():
        print(f"[compare] FAILED {run_id}:\n{trace}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
