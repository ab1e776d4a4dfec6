"""The packaged hyperparameter registry (rl-zoo3 format): the YAML files, their entries, and loading one.

The YAML files in ``hyperparams/`` are the ones rl-zoo3 reads with ``--conf-file``; this module reads the
same files for experiments run from Python. It must not import ``rl_zoo3``
(see :mod:`sb3_paramact.zoo.hyperparams_command`).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.zoo.settings import (
    KNOWN_ALGOS,
    Settings,
    _check_algo,
    _check_keys,
    validate_settings,
)


def hyperparams_dir() -> Path:
    """Return the folder holding one ``<algo>.yml`` per known algo: the packaged copy or, in a checkout, the source one.

    :raises FileNotFoundError: if neither exists (a broken installation)
    """
    package = Path(__file__).resolve().parent.parent
    # Installed wheel: sb3_paramact/hyperparams; source checkout and editable install: <repo>/hyperparams.
    candidates = (package / "hyperparams", package.parent / "hyperparams")
    for candidate in candidates:
        if all((candidate / f"{algo}.yml").is_file() for algo in KNOWN_ALGOS):
            return candidate
    raise FileNotFoundError(f"sb3_paramact's hyperparameter files were not found in {[str(c) for c in candidates]}")


def hyperparams_file(algo: str) -> Path:
    """Return the path of the YAML file of ``algo``, for rl-zoo3's ``--conf-file``.

    :param algo: One of :data:`KNOWN_ALGOS`
    """
    return hyperparams_dir() / f"{_check_algo(algo)}.yml"


def read_conf_file(path: Path) -> dict[str, dict[str, Any]]:
    """Read an rl-zoo3 hyperparameter YAML file (``--conf-file``): env id (or ``default``) -> its settings.

    :param path: The file, e.g. one of :func:`hyperparams_file` or one written by ``sb3-paramact tuned``
    :raises ValueError: if it cannot be read or is not such a mapping
    """
    try:
        with Path(path).open(encoding="utf-8") as file:
            data = yaml.safe_load(file)
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"{str(path)!r} cannot be read as rl-zoo3 YAML: {error}") from None
    if not isinstance(data, dict) or not all(isinstance(entry, dict) for entry in data.values()):
        raise ValueError(f"{path} must map each env id to a mapping of settings")
    return data


def conf_entry(entries: dict[str, dict[str, Any]], env_id: str) -> dict[str, Any] | None:
    """The entry rl-zoo3 takes for ``env_id`` from a file's ``entries``: the env's own, else ``default``, else None."""
    return entries.get(env_id, entries.get("default"))


def _read_registry(algo: str) -> dict[str, dict[str, Any]]:
    return read_conf_file(hyperparams_file(algo))


def known_envs(algo: str) -> list[str]:
    """Return the env ids that have an entry for ``algo``, in file order.

    :param algo: One of :data:`KNOWN_ALGOS`
    """
    return list(_read_registry(algo))


def compose_settings(
    algo: str,
    env_id: str,
    policy: str,
    overrides: dict[str, Any] | None = None,
    entry: dict[str, Any] | None = None,
    source: str | None = None,
) -> dict[str, Any]:
    """The registry's entry for ``(algo, env_id)`` (or ``entry``) with ``policy`` and ``overrides``, not yet validated.

    For callers that add to the entry before validating it once (``compare``'s variants add a callback);
    others call :func:`load_hyperparams`.

    :param entry: Settings that replace the registry's entry (one of an rl-zoo3 ``--conf-file``), or None
    :param source: Where ``entry`` comes from, for the messages
    :raises ValueError: for an unknown algo, env or override key, or an override of ``policy``
    """
    _check_algo(algo)
    if entry is None:
        registry = _read_registry(algo)
        if env_id not in registry:
            raise ValueError(f"env_id must be one of {list(registry)} for {algo}, got {env_id!r}")
        entry, source = registry[env_id], str(hyperparams_file(algo))
    settings = copy.deepcopy(entry)
    if "n_timesteps" not in settings:  # rl-zoo3 requires it too
        raise ValueError(f"the {algo} entry of {env_id} in {source} has no n_timesteps")
    overrides = dict(overrides or {})
    if "policy" in overrides:
        raise ValueError(f"override 'policy' is not allowed: choose it with variant= (one of {sorted(HEAD_VARIANTS)})")
    _check_keys(algo, list(overrides), "override key")
    settings.update(copy.deepcopy(overrides))
    settings["policy"] = policy
    return settings


def load_hyperparams(
    algo: str, env_id: str, variant: str = "param", overrides: dict[str, Any] | None = None
) -> Settings:
    """Return the registry's settings for ``(algo, env_id)`` with the variant's policy and ``overrides`` applied.

    The entry is the one rl-zoo3 reads with ``--conf-file``; the variants differ only in ``policy``. An
    override replaces the whole value, as rl-zoo3's ``-params`` does. The result is a fresh deep copy,
    validated once (a :class:`Settings`).

    :param algo: One of :data:`KNOWN_ALGOS`
    :param env_id: An env id of the registry, see :func:`known_envs`
    :param variant: A key of :data:`HEAD_VARIANTS`: ``"param"`` (ParamTanhPolicy) or ``"classic"`` (ClassicTanhPolicy)
    :param overrides: Settings to replace or add: constructor arguments of the algorithm or rl-zoo3 keys
        such as ``n_timesteps`` (not ``policy``: choose it with ``variant``)
    :raises ValueError: for an unknown algo, env, variant or override key, or an invalid value
    """
    _check_algo(algo)
    if variant not in HEAD_VARIANTS:
        raise ValueError(f"variant must be one of {sorted(HEAD_VARIANTS)}, got {variant!r}")
    return validate_settings(algo, compose_settings(algo, env_id, HEAD_VARIANTS[variant], overrides))
