"""``sb3-paramact compare``: train actor variants side by side under the project's protocol and report.

Example: ``sb3-paramact compare --preset quick --out results/quick``. Rerunning the same command reuses
every run whose record verifies, redoes damaged ones, and rewrites the report from all finished runs;
``--report-only`` rewrites the report without training anything.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_paramact.common.arguments import CommandParser
from sb3_paramact.common.extras import MissingExtraError, report_missing_extra, require_extra
from sb3_paramact.experiments.common.options import (
    add_shared_options,
    check_out_dir,
    parse_variants,
    portable_argv,
    positive_int,
)
from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.progress import summary_counts
from sb3_paramact.experiments.common.records import check_folder_of, check_regular_file
from sb3_paramact.experiments.common.records import open_compare_store as open_store
from sb3_paramact.experiments.common.variants import DEFAULT_VARIANTS, VARIANTS
from sb3_paramact.experiments.compare.grid import build_grid, read_conf_entries
from sb3_paramact.experiments.compare.presets import PRESETS
from sb3_paramact.experiments.compare.spec import ENGINES, EPISODE_CUTS, RunSpec
from sb3_paramact.zoo.settings import KNOWN_ALGOS

if TYPE_CHECKING:  # the claims module needs scipy, which --help does not
    from sb3_paramact.experiments.compare.claims import ClaimSet

DEFAULT_PRESET = "quick"


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        allow_abbrev=False,
        prog="sb3-paramact compare",
        description="Train the actor variants under the project's protocol (modelled on the paper's) and report the "
        "paper's tables with "
        "confidence intervals, a Welch test and action smoothness.",
        epilog="presets: " + "; ".join(f"{name}: {preset.description}" for name, preset in PRESETS.items()),
    )
    add_shared_options(parser, KNOWN_ALGOS, list(PRESETS), list(VARIANTS))
    parser.set_defaults(preset=DEFAULT_PRESET)
    parser.add_argument("--envs", nargs="+", help="environments (default: the preset's)")
    parser.add_argument(
        "--conf-file",
        dest="conf_files",
        action="append",
        type=Path,
        default=[],
        metavar="FILE",
        help="an rl-zoo3 hyperparameter YAML file (e.g. from sb3-paramact tuned) whose entry of each env replaces "
        "the registry's for the variants of the entry's policy (repeatable: one file per tuned policy; --set "
        "still applies over it)",
    )
    parser.add_argument("--trials", type=positive_int("--trials"), help="test trials per best model")
    parser.add_argument("--episodes", type=positive_int("--episodes"), help="episodes per test trial")
    parser.add_argument("--eval-freq", type=positive_int("--eval-freq"), help="steps between checkpoint evaluations")
    parser.add_argument(
        "--train-episode-steps",
        type=positive_int("--train-episode-steps"),
        help="cut every training episode at this many steps, as a time limit (the paper: 200); test episodes "
        "keep --max-steps (default: the preset's, else the env's own limit)",
    )
    parser.add_argument(
        "--train-episode-cut",
        choices=EPISODE_CUTS,
        help="how --train-episode-steps ends a training episode: time-limit (SB3 bootstraps through the cut; the "
        "default) or terminal (done=True at the cut, as a 2020 DDPG loop most likely did)",
    )
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        help="what trains the runs: sb3 (SB3's learn, one seed per worker; the default) or stacked (each cell's "
        "seeds together in one worker, DDPG/TD3/SAC/TQC/CrossQ only: docs/stacked-seeds.md); runs of the two "
        "engines have different ids, so a report never pools them",
    )
    parser.add_argument(
        "--bootstrap-reps",
        type=positive_int("--bootstrap-reps"),
        help="Monte-Carlo bootstrap repetitions (default: enumerated exactly where the seeds are few, else 50000)",
    )
    parser.add_argument(
        "--until-decided",
        action="store_true",
        help="grow each declared claim's pair in rounds of seeds per variant until its verdict is decided or "
        "its maximum reached (the claims and their looks: --claims, else the paper's, "
        "sb3_paramact/experiments/compare/paper-claims.yaml); resumes from the finished records",
    )
    parser.add_argument(
        "--claims",
        type=Path,
        metavar="FILE",
        help="a claims file (YAML: docs/claims.md) whose claims the report judges and --until-decided grows, and "
        "whose variants --variants may name (default --envs and --variants: the claims' own); copied into --out "
        "with its checksum at the grid's first use, so that a later change is refused (default: the paper's claims)",
    )
    parser.add_argument(
        "--plan",
        type=Path,
        metavar="FILE",
        help="print each claim of the claims file FILE's chances of ending held, not held or not decided at "
        "a range of seed sds, and the runs and compute they take; trains nothing",
    )
    parser.add_argument(
        "--report-only", action="store_true", help="rewrite the report from the finished records; train nothing"
    )
    parser.add_argument(
        "--report-dir",
        type=Path,
        help="where the report, its tables and figures go (default: --out); records and runs stay in --out",
    )
    parser.add_argument(
        "--allow-fewer",
        action="store_true",
        help="write the report even where it holds fewer runs than the one it replaces (without it, such a "
        "report is refused and the runs it would leave out are named)",
    )
    parser.add_argument(
        "--track",
        type=track_value,
        metavar="mlflow[:URI]|wandb[:PROJECT]",
        help="log each finished run's record to MLflow (URI: a tracking URI, default MLflow's own) or Weights & "
        "Biases (PROJECT, default the --out folder's name), once per record (off by default: docs/compare.md)",
    )
    parser.add_argument(
        "--track-experiment",
        metavar="NAME",
        help="the MLflow experiment (or W&B project) of --track (default: the --out folder's name)",
    )
    return parser


#: What ``--track`` takes before its optional ``:URI`` or ``:PROJECT``; as ``tracking.TRACKERS``, kept here so that
#: parsing the command line imports nothing of the trackers.
TRACKERS: tuple[str, ...] = ("mlflow", "wandb")


def track_value(value: str) -> str:
    """``--track``'s value, checked: ``mlflow``, ``mlflow:URI``, ``wandb`` or ``wandb:PROJECT``."""
    if value.partition(":")[0] not in TRACKERS:
        raise argparse.ArgumentTypeError(f"{value!r} is not one of mlflow, mlflow:URI, wandb, wandb:PROJECT")
    return value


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
    "train_episode_steps",
    "train_episode_cut",
    "engine",
)


def preset_from_args(args: argparse.Namespace) -> Preset:
    """The chosen preset with the command line's changes."""
    return PRESETS[args.preset].changed_by(args, PRESET_OPTIONS)


def grid_from_args(args: argparse.Namespace, claims: ClaimSet | None = None) -> tuple[Preset, list[RunSpec]]:
    """The preset with the command line's changes, and its runs; raises ValueError on bad input.

    :param claims: The ``--claims`` file's claims, whose variants ``--variants`` may name
    """
    preset = preset_from_args(args)
    named = dict(claims.variants) if claims else {}
    variants = parse_variants(args.variants, [*VARIANTS, *named]) if args.variants else DEFAULT_VARIANTS
    if claims and claims.claims:  # without --envs or --variants, the grid is the claims' own
        if not args.variants:
            variants = tuple(dict.fromkeys(v for claim in claims.claims for v in (claim.new, claim.baseline)))
        if not args.envs:
            preset = preset.with_changes(envs=tuple(dict.fromkeys(claim.env_id for claim in claims.claims)))
    for path in args.conf_files:
        check_regular_file(path, "--conf-file")  # before anything opens it: a FIFO would block the read
    if args.conf_files:
        bases = tuple(dict.fromkeys(named[v].base if v in named else v for v in variants))
        preset = preset.with_changes(conf_entries=read_conf_entries(args.conf_files, preset.envs, bases))
    return preset, build_grid(preset, variants, dict(args.overrides), args.n_timesteps, named=named)


def read_claims_option(path: Path | None, option: str = "--claims") -> ClaimSet | None:
    """The claims of ``--claims`` (or ``--plan``) FILE, None without it; raises ValueError on a bad file."""
    if path is None:
        return None
    check_regular_file(path, option)
    from sb3_paramact.experiments.compare.claims import read_claims

    return read_claims(path)


def check_has_runs(out: Path, specs: list[RunSpec]) -> None:
    """For ``--report-only``: check that ``out`` holds a record of at least one run of the grid.

    :raises ValueError: naming the folder, so that a mistyped ``--out`` creates nothing
    """
    store = open_store(out)
    if any(store.path(spec.run_id).is_file() for spec in specs):
        return
    others = len(store.run_ids())
    if not others:
        raise ValueError(f"--report-only: --out {str(out)!r} holds no runs (no records/*.json); give a grid's folder")
    raise ValueError(
        f"--report-only: none of the {len(specs)} runs asked for has a record in --out {str(out)!r} (it holds "
        f"{others} of other settings); give the options the grid ran with"
    )


#: Options that change how a grid runs, not what it holds: the report's command line leaves them out, so that
#: a rebuild (``--report-only``) writes the same report as the invocation that trained the grid.
RUN_OPTIONS: dict[str, int] = {
    "--report-only": 0,
    "--allow-fewer": 0,
    "--workers": 1,
    "--backend": 1,
    "--ray-address": 1,
    "--track": 1,
    "--track-experiment": 1,
}


class Refused(ValueError):
    """An invocation refused once the folder's records are read (e.g. a report of fewer runs than before)."""


def check_not_fewer(report_dir: Path, specs: list[RunSpec], allow_fewer: bool) -> None:
    """Refuse a report that would leave out runs that the report it replaces holds, unless ``allow_fewer``.

    A run of the grid that is damaged or failed still counts: the report names it as missing.

    :raises Refused: naming the folder, how many runs would go, one of them, and the options that keep them
    """
    from sb3_paramact.experiments.compare.report import reported_runs

    before = reported_runs(report_dir)
    gone = [run_id for run_id in before if run_id not in {spec.run_id for spec in specs}]
    if not gone:
        return
    what = (
        f"{report_dir / 'runs.jsonl'} holds {len(before)} runs; this report would leave out {len(gone)} of them "
        f"(e.g. {gone[0]})"
    )
    if allow_fewer:
        print(f"[compare] --allow-fewer: {what}; writing the smaller report", file=sys.stderr)
        return
    raise Refused(
        f"{what}: give the options of the command in {report_dir / 'report.md'} (e.g. --until-decided or "
        f"--seeds), or --allow-fewer to write the smaller report"
    )


def left_out_line(store: Any, specs: list[RunSpec]) -> str | None:
    """A line saying how many finished runs of the folder the report leaves out and how to include them."""
    asked = {spec.run_id for spec in specs}
    left = [run_id for run_id in store.run_ids() if run_id not in asked and store.is_done(run_id)]
    if not left:
        return None
    return (
        f"[compare] the report leaves out {len(left)} finished runs of {store.root} (e.g. {left[0]}): "
        f"--until-decided adds the declared claims' further seeds, and --seeds, --variants, --envs or --set "
        f"select other runs"
    )


def grid_command(argv: list[str]) -> str:
    """The command line that makes this grid: ``argv`` without :data:`RUN_OPTIONS` (and their values)."""
    kept, skip = [], 0
    for token in argv:
        name = token.split("=", 1)[0]
        if skip:
            skip -= 1
        elif name in RUN_OPTIONS:
            skip = RUN_OPTIONS[name] if "=" not in token else 0
        else:
            kept.append(token)
    return " ".join(["sb3-paramact compare", *kept])


def seeds_per_variant(specs: list[RunSpec]) -> int | str:
    """How many seeds each variant of the report has: one number where all have as many, else per env (and per
    variant where an env's differ), e.g. after ``--until-decided`` grew one claim's pair."""
    seeds: dict[str, dict[str, set[int]]] = {}
    for spec in specs:
        seeds.setdefault(spec.env_id, {}).setdefault(spec.reported_as, set()).add(spec.seed)
    counts = {env: {variant: len(s) for variant, s in variants.items()} for env, variants in seeds.items()}
    every = {n for per_variant in counts.values() for n in per_variant.values()}
    if len(every) <= 1:
        return every.pop() if every else 0

    def one(per_variant: dict[str, int]) -> str:
        if len(set(per_variant.values())) == 1:
            return str(next(iter(per_variant.values())))
        return ", ".join(f"{variant} {n}" for variant, n in per_variant.items())

    return "; ".join(f"{env} {one(per_variant)}" for env, per_variant in counts.items())


#: How the report's header names each way of cutting training episodes.
_CUT_WORDS: dict[str, str] = {"time-limit": "a time limit", "terminal": "a terminal state"}


def _header(
    args: argparse.Namespace, preset: Preset, command: str, specs: list[RunSpec], claims: ClaimSet | None = None
) -> dict[str, Any]:
    return {
        "command": command,
        **({"claims file": f"{claims.path} (sha256 {claims.sha256}, copied into --out)"} if claims else {}),
        "preset": args.preset,
        "algo": preset.algo,
        "envs": ", ".join(preset.envs),
        "seeds per variant": seeds_per_variant(specs),
        "test protocol": f"{preset.trials} trials x {preset.episodes} episodes, at most {preset.max_steps} steps",
        **(
            {"training episodes": f"cut at {preset.train_episode_steps} steps ({_CUT_WORDS[preset.train_episode_cut]})"}
            if preset.train_episode_steps
            else {}
        ),
        **(
            {"engine": f"{preset.engine}: each cell's seeds trained together in one process (docs/stacked-seeds.md)"}
            if preset.engine != "sb3"
            else {}
        ),
        **(
            {
                "conf files": ", ".join(str(path) for path in args.conf_files),
                "overrides of the conf files' entries (the preset's stay off them)": dict(args.overrides),
            }
            if args.conf_files
            else {}
        ),
        "overrides of the registry": {**preset.overrides, **dict(args.overrides)},
        **{
            f"overrides for {env}": preset.overrides_for(env, dict(args.overrides))
            for env in preset.envs
            if env in preset.env_overrides
        },
    }


def _until_decided(
    args: argparse.Namespace,
    preset: Preset,
    specs: list[RunSpec],
    store: Any,
    run: Callable[[list[RunSpec]], None] | None,
    failed: dict[str, str],
    claims: ClaimSet | None = None,
) -> tuple[list[RunSpec], str]:
    """Run rounds of the claims' seeds until each is decided or at its maximum (no rounds when ``run`` is
    None); returns the grid with every finished seed of the claims' pairs, and a summary of the rounds."""
    from sb3_paramact.experiments.compare.rounds import claim_states, finished_extra_specs, state_line

    variants = tuple(dict.fromkeys(spec.reported_as for spec in specs))
    rounds = 0
    while True:
        states = claim_states(preset, variants, dict(args.overrides), store, claims)
        for state in states:
            print(f"[compare] {state_line(state)}", file=sys.stderr)
        todo = [spec for state in states for spec in state.next_round()]
        if run is None or not todo or failed:
            break
        run(todo)
        rounds += 1
    if not states:
        print("[compare] --until-decided: no declared claim has its env and pair in this grid", file=sys.stderr)
    return [*specs, *finished_extra_specs(states, store, specs)], f"; {rounds} rounds of seeds"


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; returns 0 when every run finished, 1 if some failed or a file could not be written,
    2 on bad input, 128 + the signal when interrupted."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.plan is not None:
        return _plan(parser, args)
    try:
        claims = read_claims_option(args.claims)
        preset, specs = grid_from_args(args, claims)
        out = args.out or Path("results") / f"compare-{args.preset}"
        check_folder_of(out, "compare")
        if args.report_dir:
            check_folder_of(args.report_dir, "compare", "--report-dir")
        if args.report_only:
            check_has_runs(out, specs)
        out_dir = check_out_dir(out)
        report_dir = check_out_dir(args.report_dir, "--report-dir") if args.report_dir else out_dir
        from sb3_paramact.experiments.compare.claims import pin_claims

        pin_claims(out_dir, claims, write=not args.report_only)
    except MissingExtraError as error:  # an env's own package (Box2D), found while the grid is checked
        return report_missing_extra(parser.prog, error)
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    try:
        # scipy for the statistics, matplotlib for the figures; to train, TensorBoard (each run logs to it).
        require_extra("experiments", ("sb3_paramact.experiments.stats", "matplotlib.figure"), "this command")
        if not args.report_only:
            require_extra("experiments", ("torch.utils.tensorboard",), "this command")
    except MissingExtraError as error:
        return report_missing_extra(parser.prog, error)
    try:
        tracker = _open_tracker(args, out_dir)
    except MissingExtraError as error:
        return report_missing_extra(parser.prog, error)
    except ValueError as error:
        parser.error(str(error))
    from sb3_paramact.experiments.common.backends import GRID_STOPS, check_backend, interruptible, stop_message

    if not args.report_only:
        try:
            check_backend(args.backend, args.ray_address)
        except ValueError as error:
            parser.error(str(error))

    try:
        with interruptible():
            return _run(args, preset, specs, out_dir, report_dir, argv, tracker, claims)
    except Refused as error:
        parser.error(str(error))
    except GRID_STOPS as error:
        line, code = stop_message("compare", error)
        print(line, file=sys.stderr)
        return code


def _run(
    args: argparse.Namespace,
    preset: Preset,
    specs: list[RunSpec],
    out_dir: Path,
    report_dir: Path,
    argv: list[str] | None,
    tracker: Any = None,
    claims: ClaimSet | None = None,
) -> int:
    from sb3_paramact.experiments.common.backends import run_tasks
    from sb3_paramact.experiments.common.locks import holding
    from sb3_paramact.experiments.compare.report import write_report
    from sb3_paramact.experiments.compare.stacked_worker import execute_stacked, group_cells
    from sb3_paramact.experiments.compare.worker import CompareTask, execute_task, finished_line

    given = sys.argv[1:] if argv is None else argv
    command = "sb3-paramact compare " + " ".join(portable_argv(given))
    invocation = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    store = open_store(out_dir)
    failed: dict[str, str] = {}
    trained: dict[str, None] = {}  # every round's, in order
    reused: dict[str, None] = {}

    def run(todo: list[RunSpec]) -> None:
        stacked = preset.engine == "stacked"
        result = run_tasks(
            [CompareTask(spec, command, invocation) for spec in _distinct(todo)],
            execute_stacked if stacked else execute_task,
            store,
            label="compare",
            workers=args.workers or os.cpu_count() or 1,
            backend=args.backend,
            ray_address=args.ray_address,
            on_output=finished_line,
            group=group_cells if stacked else None,  # type: ignore[arg-type]
        )
        failed.update(result.failed)
        trained.update(dict.fromkeys(result.finished))
        reused.update(dict.fromkeys(result.skipped))

    if not args.report_only:
        if not args.until_decided and not args.allow_fewer:  # the grid is known: refuse before training
            check_not_fewer(report_dir, specs, args.allow_fewer)
        run(specs)
    counts = ""
    if args.until_decided:
        specs, rounds = _until_decided(args, preset, specs, store, None if args.report_only else run, failed, claims)
        counts = rounds
    if args.report_only:
        damages = [store.verify(spec.run_id) for spec in _distinct(specs)]
        for damage in damages:
            if damage is not None:
                what = f"not run yet (no {damage.path})" if damage.reason == "no record" else str(damage)
                print(f"[compare] not in the report: {what}; rerun without --report-only to run it", file=sys.stderr)
        if damages.count(None) == 0:
            print(
                f"[compare] none of the {len(specs)} runs' records verifies: the report holds no run, and the "
                f"figures of the runs it held are removed",
                file=sys.stderr,
            )
        counts = f"report only: {damages.count(None)} of {len(damages)} runs finished"
    else:
        # A run trained in one round and reused in a later one counts once, as trained.
        again = [run_id for run_id in reused if run_id not in trained]
        counts = summary_counts(list(trained), again, list(failed)) + counts
    header = _header(args, preset, grid_command(portable_argv(given)), specs, claims)
    # Another process on the same folder may be writing its report: one set of files at a time.
    with holding(report_dir / ".report.lock"):
        check_not_fewer(report_dir, specs, args.allow_fewer)
        report = write_report(out_dir, specs, header, args.bootstrap_reps, report_dir, claims)
    left_out = left_out_line(store, specs)
    if left_out:
        print(left_out, file=sys.stderr)
    print(f"[compare] {counts}; report: {report}", file=sys.stderr)
    tracked = _track(tracker, store, specs) if tracker is not None else True
    for run_id, trace in failed.items():
        print(f"[compare] FAILED {run_id}:\n{trace}", file=sys.stderr)
    return 1 if failed or not tracked else 0


def _distinct(specs: list[RunSpec]) -> list[RunSpec]:
    """``specs`` with each run once: two names a claims file gives the same settings share their runs."""
    first: dict[str, RunSpec] = {}
    for spec in specs:
        first.setdefault(spec.run_id, spec)
    return list(first.values())


def _plan(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``--plan FILE``: print each claim's chances and compute (:mod:`~sb3_paramact.experiments.compare.plan`)."""
    from sb3_paramact.experiments.compare.plan import plan_lines

    try:
        claims = read_claims_option(args.plan, "--plan")
    except ValueError as error:
        parser.error(str(error))
    assert claims is not None
    out = args.out or Path("results") / f"compare-{args.preset}"
    print("\n".join(plan_lines(claims, out if out.is_dir() else None)))
    return 0


def _open_tracker(args: argparse.Namespace, out_dir: Path) -> Any:
    """``--track``'s tracker (None without it), opened before anything trains so that a missing package or a bad
    URI stops the command at once.

    :raises MissingExtraError: if mlflow or wandb is not installed
    :raises ValueError: naming ``--track``, if its store cannot be opened
    """
    if args.track is None:
        return None
    from sb3_paramact.experiments.compare.tracking import open_tracker

    try:
        return open_tracker(args.track, args.track_experiment or out_dir.resolve().name, out_dir)
    except MissingExtraError:
        raise
    except Exception as error:  # the tracking library's own errors (a bad URI, a refused connection)
        raise ValueError(f"--track {args.track}: {type(error).__name__}: {error}") from error


def _track(tracker: Any, store: Any, specs: list[RunSpec]) -> bool:
    """Log the grid's finished records not logged before; False (after one line saying why) if logging failed."""
    from sb3_paramact.experiments.compare.tracking import track_records

    done = [spec.run_id for spec in specs if store.is_done(spec.run_id)]
    try:
        logged, again = track_records(tracker, ((store.load(run_id), store.path(run_id)) for run_id in done))
    except Exception as error:  # the report is written: say what failed and exit 1
        print(
            f"[compare] --track: logging to {tracker.description} failed: {type(error).__name__}: {error}",
            file=sys.stderr,
        )
        return False
    print(
        f"[compare] --track: {logged} records logged to {tracker.description}, {again} logged before", file=sys.stderr
    )
    return True


if __name__ == "__main__":
    sys.exit(main())
