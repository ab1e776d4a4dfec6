"""A run's settings, resolved once from every source in one order of precedence.

Lowest first; a later source replaces a key of an earlier one, as rl-zoo3's ``-params`` does:

1. the entry: the registry's for the algorithm (its CAPS form for a CAPS variant) and env, or a
   ``--conf-file`` entry of that env and the variant's policy (not for CAPS variants, whose entries hold the
   CAPS settings);
2. the preset's ``overrides``, then its ``env_overrides`` of the env; over a ``--conf-file`` entry only their
   ``n_timesteps`` applies (a tuned entry keeps its own settings);
3. the budget: ``--n-timesteps``, else the preset's ``n_timesteps``;
4. ``--set``, ``n_timesteps`` included (it must agree with ``--n-timesteps``);
5. the variant: its policy, a named variant's settings and head options (a claims file's ``variants:``), and for
   a lock/unlock variant the schedule's callback (each phase a tenth of the budget resolved above).

:func:`resolve_settings` returns them validated once (a :class:`~sb3_paramact.zoo.settings.Settings`); the
grid, the worker, the record and ``learn`` read them as they are. The budget lives in them as ``n_timesteps``,
where rl-zoo3 keeps it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.variants import (
    LOCKSTEP_CALLBACK,
    LOCKSTEP_PHASE_FRACTION,
    VARIANTS,
    NamedVariant,
)
from sb3_paramact.zoo.registry import compose_settings
from sb3_paramact.zoo.settings import Settings, refuse_unapplied, validate_settings


@dataclass(frozen=True)
class SettingSources:
    """Every source of a grid's settings but the registry, as the command line and the preset give them.

    :param algo: The command's algorithm (``--algo``); a CAPS variant takes its CAPS form
    :param overrides: The preset's settings for every env
    :param env_overrides: Env id -> the preset's settings for that env
    :param n_timesteps: The budget of ``--n-timesteps`` or the preset (None: the entry's)
    :param set_overrides: ``--set``, as given
    :param conf_entries: ``(env id, policy name)`` -> a ``--conf-file`` entry replacing the registry's
    :param applied: The rl-zoo3 wrapping keys the command applies (``adapt``: ``n_envs``); the rest are refused
    :param named: Name -> a variant a claims file names, over its base
    """

    algo: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    env_overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    n_timesteps: int | None = None
    set_overrides: Mapping[str, Any] = field(default_factory=dict)
    conf_entries: Mapping[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    applied: tuple[str, ...] = ()
    named: Mapping[str, NamedVariant] = field(default_factory=dict)

    @classmethod
    def of(
        cls,
        preset: Preset,
        set_overrides: Mapping[str, Any],
        option: int | None,
        applied: tuple[str, ...] = (),
        named: Mapping[str, NamedVariant] | None = None,
    ) -> SettingSources:
        """The sources of ``preset`` (with the command line's options applied), ``--set`` and ``--n-timesteps``.

        :param option: The ``--n-timesteps`` value (already in ``preset``), or None
        :param named: The variants a claims file names

        :raises ValueError: for a ``--set n_timesteps`` that is no positive whole number or that contradicts
            ``--n-timesteps``, or a ``--set`` wrapping key the command does not apply
        """
        set_overrides = dict(set_overrides)
        if "n_timesteps" in set_overrides:
            budget = _whole_budget(set_overrides["n_timesteps"])
            if option is not None and option != budget:
                raise ValueError(
                    f"--set n_timesteps={set_overrides['n_timesteps']} and --n-timesteps {option} disagree; give one "
                    "of them"
                )
            set_overrides["n_timesteps"] = budget
        refuse_unapplied(set_overrides, "--set", applied)
        return cls(
            algo=preset.algo,
            overrides=preset.overrides,
            env_overrides=preset.env_overrides,
            n_timesteps=preset.n_timesteps,
            set_overrides=set_overrides,
            conf_entries=preset.conf_entries,
            applied=applied,
            named=dict(named or {}),
        )


def _whole_budget(value: Any) -> int:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or not float(value).is_integer() or value <= 0:
        raise ValueError(
            f"--set n_timesteps (the training budget, as --n-timesteps) must be a positive whole number, got {value!r}"
        )
    return int(value)


def resolve_settings(sources: SettingSources, env_id: str, variant: str) -> Settings:
    """The settings of ``variant``'s runs on ``env_id``, from ``sources`` in the module's order, validated once.

    :param sources: What the command line and the preset give
    :param env_id: An env of the registry, or of a ``--conf-file`` entry
    :param variant: A key of :data:`~sb3_paramact.experiments.common.variants.VARIANTS` or of ``sources.named``
    :raises ValueError: naming the bad env, key or value
    """
    named = sources.named.get(variant)
    chosen = VARIANTS[named.base if named else variant]
    algo = chosen.algo(sources.algo)
    entry = None if chosen.caps else sources.conf_entries.get((env_id, chosen.policy))
    if named and named.conf_entries:
        entry = named.conf_entry(env_id)
        if entry is None:
            raise ValueError(f"variant {variant}: its conf_file has no entry for {env_id} (nor a default)")
    preset = {**sources.overrides, **sources.env_overrides.get(env_id, {})}
    if entry is not None:
        preset = {key: value for key, value in preset.items() if key == "n_timesteps"}
    budget = {} if sources.n_timesteps is None else {"n_timesteps": sources.n_timesteps}
    overrides = {**preset, **budget, **sources.set_overrides, **(named.settings if named else {})}
    settings = compose_settings(algo, env_id, chosen.policy, overrides, entry, "--conf-file")
    if named:
        settings = named.with_head(settings)
    if chosen.lockstep:
        steps = settings["n_timesteps"]  # checked with the rest below; a bad one gives phases of 1 until then
        phase = max(1, int(steps * LOCKSTEP_PHASE_FRACTION)) if isinstance(steps, int | float) else 1
        callbacks = settings.get("callback") or []
        callbacks = copy.deepcopy(callbacks if isinstance(callbacks, list) else [callbacks])
        callbacks.append({LOCKSTEP_CALLBACK: {"trunk_steps": phase, "head_steps": phase}})
        settings["callback"] = callbacks
    checked = validate_settings(algo, settings)
    refuse_unapplied(checked, f"the {algo} settings of {env_id} (registry and preset):", sources.applied)
    return checked
