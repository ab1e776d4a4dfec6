"""The comparison grid: a preset with the command line's changes, and one :class:`RunSpec` per run."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sb3_paramact.common.smoothness import MIN_STEPS
from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.run_settings import SettingSources, resolve_settings
from sb3_paramact.experiments.common.variants import VARIANTS, NamedVariant
from sb3_paramact.experiments.compare.spec import ENGINES, EPISODE_CUTS, MAX_SEED, RunSpec
from sb3_paramact.experiments.compare.stacked_worker import check_stacked_cell
from sb3_paramact.experiments.compare.worker import check_run
from sb3_paramact.stacked import ENGINE_NAME
from sb3_paramact.zoo.building import check_buildable
from sb3_paramact.zoo.registry import conf_entry, known_envs, read_conf_file


def read_conf_entries(
    files: list[Path], envs: tuple[str, ...], variants: tuple[str, ...]
) -> dict[tuple[str, str], dict[str, Any]]:
    """``--conf-file``: each file's entry of each env (or its ``default``), by ``(env id, its policy)``.

    An entry replaces the registry's for the variants of its policy, as :attr:`Preset.conf_entries` says.

    :raises ValueError: for a file that cannot be read, gives no entry of a variant that runs, or gives an
        entry that another file gives too
    """
    policies = {VARIANTS[variant].policy for variant in variants if not VARIANTS[variant].caps}
    found: dict[tuple[str, str], dict[str, Any]] = {}
    sources: dict[tuple[str, str], Path] = {}
    for path in files:
        try:
            entries = read_conf_file(path)
        except ValueError as error:
            raise ValueError(f"--conf-file {error}") from None
        used = False
        for env_id in envs:
            entry = conf_entry(entries, env_id)
            if entry is None or entry.get("policy") not in policies:
                continue
            key = (env_id, entry["policy"])
            if key in found:
                raise ValueError(f"--conf-file {path} and {sources[key]} both give the {key[1]} entry of {env_id}")
            found[key], sources[key], used = entry, path, True
        if not used:
            raise ValueError(
                f"--conf-file {path} has no entry for {list(envs)} whose policy is that of a variant that runs (one "
                f"of {sorted(policies)}; CAPS variants keep the registry's)"
            )
    return found


def _check_preset(preset: Preset) -> None:
    """Refuse the grid's own options that no run could apply: the episode cap, engine, envs and seeds."""
    if preset.max_steps is not None and preset.max_steps < MIN_STEPS:
        raise ValueError(
            f"--max-steps must be at least {MIN_STEPS}: the smoothness of a test episode compares consecutive "
            f"actions; got {preset.max_steps}"
        )
    if preset.train_episode_cut not in EPISODE_CUTS:
        raise ValueError(f"--train-episode-cut must be one of {list(EPISODE_CUTS)}, got {preset.train_episode_cut!r}")
    if preset.train_episode_cut != "time-limit" and preset.train_episode_steps is None:
        raise ValueError(
            f"--train-episode-cut {preset.train_episode_cut} needs --train-episode-steps (the cut's length in steps)"
        )
    if preset.engine not in ENGINES:
        raise ValueError(f"--engine must be one of {list(ENGINES)}, got {preset.engine!r}")
    repeated = sorted({env for env in preset.envs if preset.envs.count(env) > 1})
    if repeated:
        raise ValueError(f"--envs must be distinct (each env is one set of runs), got {repeated} more than once")
    out_of_range = [seed for seed in preset.seeds if not 0 <= seed <= MAX_SEED]
    if out_of_range:
        raise ValueError(f"--seeds must lie in 0..{MAX_SEED} (the range SB3 seeds numpy with), got {out_of_range}")


def build_grid(
    preset: Preset,
    variants: tuple[str, ...],
    set_overrides: dict[str, Any],
    option: int | None = None,
    named: Mapping[str, NamedVariant] | None = None,
) -> list[RunSpec]:
    """Every run of ``preset`` for ``variants``, with ``--set``'s ``set_overrides`` over the preset's own.

    :param option: The ``--n-timesteps`` value (already in ``preset``), which a ``--set n_timesteps`` must match
    :param named: The variants a claims file names (their runs carry the base's name and their own settings)

    Each env and variant's settings are resolved once here (:func:`resolve_settings`) and built once
    (policy, callbacks, noise), so that a bad setting fails before any run starts.

    :raises ValueError: naming the bad env, setting or value
    """
    _check_preset(preset)
    given = {env for env, _ in preset.conf_entries}
    unknown = [env for env in preset.envs if env not in known_envs(preset.algo) and env not in given]
    if unknown:
        raise ValueError(f"--envs: unknown {unknown} for {preset.algo}; choose from {known_envs(preset.algo)}")
    named = dict(named or {})
    sources = SettingSources.of(preset, set_overrides, option, named=named)
    specs = []
    for env_id in preset.envs:
        for variant in variants:
            settings = resolve_settings(sources, env_id, variant)
            if preset.train_episode_steps is not None and "max_episode_steps" in (settings.get("env_kwargs") or {}):
                raise ValueError(
                    f"--train-episode-steps and env_kwargs' max_episode_steps both cut {env_id}'s training episodes: "
                    "give one"
                )
            base = named[variant].base if variant in named else variant
            algo = VARIANTS[base].algo(preset.algo)
            check_buildable(algo, env_id, settings)
            eval_freq = preset.eval_freq or max(1, settings["n_timesteps"] // 20)
            for seed in preset.seeds:
                specs.append(
                    RunSpec(
                        env_id=env_id,
                        algo=algo,
                        variant=base,
                        seed=seed,
                        settings=settings,
                        eval_freq=eval_freq,
                        eval_episodes=preset.eval_episodes,
                        trials=preset.trials,
                        episodes=preset.episodes,
                        max_steps=int(preset.max_steps or 500),
                        train_episode_steps=preset.train_episode_steps,
                        engine=preset.engine,
                        train_episode_cut=preset.train_episode_cut,
                        name=variant if variant in named else "",
                    )
                )
            # Every engine's runs alike, before any starts: the cell's first run built, its env stepped once.
            if preset.seeds:
                check_cell = check_stacked_cell if preset.engine == ENGINE_NAME else check_run
                check_cell(specs[-len(preset.seeds)])
    return specs
