"""rl-zoo3's hyperparameter search (``python -m rl_zoo3.train --optimize``) with the head's search space.

rl-zoo3 looks its samplers and converters up by ``--algo`` in two tables of ``rl_zoo3.hyperparams_opt``
(``HYPERPARAMS_SAMPLER``, ``HYPERPARAMS_CONVERTER``), which its objective reads at each trial.
:func:`install_samplers` puts this module's in them for every algorithm of
:data:`~sb3_paramact.algorithms.ALGORITHMS` and for CrossQ; ``import sb3_paramact`` calls it when rl-zoo3's
table is already imported, as it is under ``--gym-packages sb3_paramact`` (``sb3-paramact zoo`` calls it itself).

What a trial draws, by the run's policy:

- a head policy (``ParamTanhPolicy``, ``ClassicTanhPolicy`` and their Cnn/MultiInput forms): rl-zoo3's draws for
  the algorithm, then :data:`HEAD_SPACE`. The parameterised head uses them (``policy_kwargs`` ``k_range``,
  ``k_init``, ``branch_from``); the classic head draws the same values under ``unused_`` names and ignores them,
  so that a seeded sampler gives both heads the same algorithm settings trial for trial. The drawn
  ``policy_kwargs`` are merged into the run's own instead of replacing them.
- any other policy: exactly rl-zoo3's sampler.

rl-zoo3 gives a sampler neither the policy nor the settings of the run; the sampler reads them from rl-zoo3's
``ExperimentManager`` whose objective calls it (:func:`run_settings`), so that they are the ones this process
trains with, also in a resumed study. A run the study cannot take (a study of the other head, a ``k_range`` that
the space does not fit) stops at its first trial, before any draw, with one line on stderr and exit code 2.
Needs the ``zoo`` extra (rl-zoo3, Optuna).
"""

from __future__ import annotations

import copy
import importlib
import itertools
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn

from sb3_paramact.algorithms import ALGORITHMS, base_algorithm
from sb3_paramact.heads.options import BRANCH_FROM, DEFAULT_K_RANGE, HEAD_VARIANTS, K_MIN_LIMIT, HeadOptions
from sb3_paramact.zoo.settings import parse_policy_kwargs

if TYPE_CHECKING:
    import optuna

Sampler = Callable[["optuna.Trial", int, int, dict[str, Any]], dict[str, Any]]
Converter = Callable[[dict[str, Any]], dict[str, Any]]

#: The head's search space: Optuna name -> (low, high, log scale) of a float, or the choices of a categorical.
#: ``k_max`` is the upper bound of ``k_range`` (its lower bound stays the run's, 0.1 by default).
HEAD_SPACE: dict[str, tuple[float, float, bool] | tuple[str, ...]] = {
    "k_max": (5.0, 1000.0, True),
    "k_init": (0.25, 4.0, True),
    "branch_from": BRANCH_FROM,
}
#: The prefix of the head's names in a trial of the classic head, which draws them without using them.
UNUSED_PREFIX = "unused_"

#: CrossQ's ``net_arch`` choices (actor ``pi``, critic ``qf``): CrossQ's critics are wide (sb3-contrib: 1024).
CROSSQ_NET_ARCH: dict[str, dict[str, list[int]]] = {
    "small": {"pi": [64, 64], "qf": [256, 256]},
    "medium": {"pi": [256, 256], "qf": [1024, 1024]},
    "big": {"pi": [256, 256], "qf": [2048, 2048]},
}

_TABLES = "rl_zoo3.hyperparams_opt"
_MARK = "sb3_paramact_head_space"  # set on this module's samplers and converters, so that installing twice is a no-op


def head_variant(algo: str, policy: Any) -> str | None:
    """``"param"`` or ``"classic"`` for a head policy of ``algo`` (a name, a dotted path or a class), else None."""
    base = ALGORITHMS.get(base_algorithm(algo))
    if base is None or base.policies is None:
        return None
    try:
        aliases = base.head_policies()
    except ImportError:  # its extra (sb3-contrib) is not installed: no head policy can run
        return None
    if isinstance(policy, str):
        if policy in aliases:
            policy = aliases[policy]
        elif "." in policy:
            module, _, name = policy.rpartition(".")
            try:
                policy = getattr(importlib.import_module(module), name)
            except (ImportError, AttributeError):
                return None
    if not isinstance(policy, type):
        return None
    return next((variant for variant, name in HEAD_VARIANTS.items() if issubclass(policy, aliases[name])), None)


def sample_head(trial: optuna.Trial, used: bool) -> dict[str, Any]:
    """Draw :data:`HEAD_SPACE`, under ``unused_`` names when ``used`` is False; returns the values by their names."""
    prefix = "" if used else UNUSED_PREFIX
    values: dict[str, Any] = {}
    for name, space in HEAD_SPACE.items():
        if isinstance(space[0], str):
            values[name] = trial.suggest_categorical(prefix + name, list(space))  # type: ignore[arg-type]
        else:
            low, high, log = space
            values[name] = trial.suggest_float(prefix + name, float(low), float(high), log=bool(log))
    return values


class StudyRefused(ValueError):
    """This run cannot add trials to the study: another policy made it, or the run's settings do not fit the space."""


def with_head(head: dict[str, Any], policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with the head's values of :data:`HEAD_SPACE` (``k_range`` keeps its lower bound).

    :raises ValueError: if the values do not make a valid head with ``policy_kwargs``' own ``k_range``
    """
    own = policy_kwargs.get("k_range", DEFAULT_K_RANGE)
    try:
        merged = {**policy_kwargs, "k_range": (float(own[0]), float(head["k_max"])), "k_init": float(head["k_init"])}
        merged["branch_from"] = head["branch_from"]
        HeadOptions(k_range=merged["k_range"], k_init=merged["k_init"], branch_from=merged["branch_from"])
    except (TypeError, ValueError, IndexError, KeyError):
        raise ValueError(_misfit(own)) from None
    return merged


def _misfit(k_range: Any) -> str:
    (init_low, init_high, _), (max_low, max_high, _) = HEAD_SPACE["k_init"], HEAD_SPACE["k_max"]
    return (
        f"the head's search space does not fit policy_kwargs k_range {k_range!r}: give a pair [k_min, k_max] with "
        f"k_min at least {K_MIN_LIMIT:.4g} and below the smallest k_init searched ({init_low}) (k_init is searched "
        f"in [{init_low}, {init_high}], k_max in [{max_low}, {max_high}]; the pair's k_max is not used)"
    )


def check_head_space(policy_kwargs: dict[str, Any]) -> None:
    """Check that every head :data:`HEAD_SPACE` can draw is valid with ``policy_kwargs`` (its ``k_range``).

    The head's bounds are linear in the drawn values, so the corners of the space stand for all of it.

    :raises StudyRefused: naming ``k_range``, ``k_init`` and the allowed lower bounds, for a run no trial can train
    """
    choices = [space[:2] if not isinstance(space[0], str) else space for space in HEAD_SPACE.values()]
    for corner in itertools.product(*choices):
        try:
            with_head(dict(zip(HEAD_SPACE, corner, strict=True)), policy_kwargs)
        except ValueError as error:
            raise StudyRefused(str(error)) from None


def _own_policy_kwargs(settings: dict[str, Any]) -> dict[str, Any]:
    value = settings.get("policy_kwargs") or {}
    return copy.deepcopy(parse_policy_kwargs(value) if isinstance(value, str) else dict(value))


def sample_params(
    algo: str,
    draw: Sampler,
    trial: optuna.Trial,
    n_actions: int,
    n_envs: int,
    additional_args: dict[str, Any],
    settings: dict[str, Any],
) -> dict[str, Any]:
    """One trial's settings for a run of ``settings``: ``draw``'s, then the head's for a head policy.

    :param algo: The ``--algo`` of the run
    :param draw: rl-zoo3's sampler of the algorithm (or :func:`sample_crossq_params`)
    :param trial: The Optuna trial
    :param n_actions: Action dimensions (rl-zoo3 passes them for the noise)
    :param n_envs: Number of environments
    :param additional_args: rl-zoo3's extra arguments of the sampler (HER)
    :param settings: The run's settings (``policy`` and ``policy_kwargs`` are read)
    :return: What rl-zoo3 puts over the run's settings; for a head policy, ``policy_kwargs`` is the run's own
        with the drawn values merged in
    :raises StudyRefused: for a parameterised head whose ``k_range`` does not fit the space (:func:`check_head_space`)
    """
    variant = head_variant(algo, settings.get("policy"))
    if variant == "param":
        check_head_space(_own_policy_kwargs(settings))  # before the first draw: no trial could train
    sampled = draw(trial, n_actions, n_envs, additional_args)
    if variant is None:
        return sampled
    head = sample_head(trial, used=variant == "param")
    policy_kwargs = {**_own_policy_kwargs(settings), **sampled.get("policy_kwargs", {})}
    if variant == "param":
        policy_kwargs = with_head(head, policy_kwargs)
    trial.set_user_attr("head", variant)
    return {**sampled, "policy_kwargs": policy_kwargs}


def convert_params(algo: str, params: dict[str, Any], policy_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """A trial's ``params`` as settings: rl-zoo3's conversion of ``algo``'s, the head's inside ``policy_kwargs``.

    The classic head's ``unused_`` values are left out.

    :param algo: The ``--algo`` of the study
    :param params: ``trial.params``
    :param policy_kwargs: The run's own ``policy_kwargs``, which the converted ones are merged into (a head
        policy's trials ran with that merge); None: only the converted ones
    :raises ValueError: for an algorithm with no search space, or head values that make no valid head
    """
    head = {name: params[name] for name in HEAD_SPACE if name in params}
    rest = {name: value for name, value in params.items() if name not in HEAD_SPACE}
    rest = {name: value for name, value in rest.items() if not name.startswith(UNUSED_PREFIX)}
    converted = base_converter(algo)(rest)
    merged = {**copy.deepcopy(policy_kwargs or {}), **converted.get("policy_kwargs", {})}
    if head:
        merged = with_head(head, merged)
    if merged:
        converted["policy_kwargs"] = merged
    return converted


def sample_crossq_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """CrossQ's search space (rl-zoo3 has none): SAC's without ``tau`` (CrossQ has no target network), with
    ``policy_delay`` and wide critics (:data:`CROSSQ_NET_ARCH`).

    :param trial: The Optuna trial
    :param n_actions: Action dimensions (unused: CrossQ's exploration is its entropy)
    :param n_envs: Number of environments (unused)
    :param additional_args: rl-zoo3's extra arguments (HER's settings are drawn with rl-zoo3's sampler)
    """
    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True)
    # 2**6 = 64 to 2**10 = 1024: the batch-renormalised critic needs batches of some size.
    batch_size_pow = trial.suggest_int("batch_size_pow", 6, 10)
    params: dict[str, Any] = {
        "one_minus_gamma": one_minus_gamma,
        "batch_size_pow": batch_size_pow,
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 0.002, log=True),
        "train_freq": trial.suggest_int("train_freq", 1, 10),
        "policy_delay": trial.suggest_int("policy_delay", 1, 5),
        "net_arch": trial.suggest_categorical("net_arch", list(CROSSQ_NET_ARCH)),
    }
    trial.set_user_attr("gamma", 1 - one_minus_gamma)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    if additional_args.get("using_her_replay_buffer"):
        params = importlib.import_module(_TABLES).sample_her_params(trial, params, additional_args["her_kwargs"])
    return convert_crossq_params(params)


def convert_crossq_params(params: dict[str, Any]) -> dict[str, Any]:
    """:func:`sample_crossq_params`' draws (``trial.params``) as CrossQ's settings."""
    settings = {
        name: value for name, value in params.items() if name not in ("one_minus_gamma", "batch_size_pow", "net_arch")
    }
    settings["gamma"] = 1 - params["one_minus_gamma"]
    settings["batch_size"] = 2 ** params["batch_size_pow"]
    settings["gradient_steps"] = params["train_freq"]  # one update per step collected, as rl-zoo3's samplers
    settings["policy_kwargs"] = {"net_arch": copy.deepcopy(CROSSQ_NET_ARCH[params["net_arch"]])}
    return settings


#: The search spaces of this package for algorithms that rl-zoo3 has none for: name -> (sampler, converter).
OWN_SPACES: dict[str, tuple[Sampler, Converter]] = {"crossq": (sample_crossq_params, convert_crossq_params)}


def _unwrapped(function: Any) -> Any:
    return getattr(function, "__wrapped__", function) if getattr(function, _MARK, False) else function


def _base_entry(algo: str, table: str, index: int) -> Any:
    """``algo``'s base algorithm's entry of rl-zoo3's ``table`` (unwrapped), else this package's own space's."""
    base = base_algorithm(algo)
    entries = getattr(importlib.import_module(_TABLES), table)
    found = _unwrapped(entries.get(base)) or OWN_SPACES.get(base, (None, None))[index]
    if found is None:
        raise ValueError(f"{algo} has no search space; known: {sorted({*entries, *OWN_SPACES})}")
    return found


def base_sampler(algo: str) -> Sampler:
    """rl-zoo3's sampler of ``algo``'s base algorithm, or this package's (CrossQ).

    :raises ValueError: for an algorithm with neither
    """
    return _base_entry(algo, "HYPERPARAMS_SAMPLER", 0)  # type: ignore[no-any-return]


def base_converter(algo: str) -> Converter:
    """rl-zoo3's converter of ``algo``'s base algorithm, or this package's (CrossQ).

    :raises ValueError: for an algorithm with neither
    """
    return _base_entry(algo, "HYPERPARAMS_CONVERTER", 1)  # type: ignore[no-any-return]


def run_settings(trial: optuna.Trial) -> dict[str, Any]:
    """The settings of the run that draws ``trial``: those of rl-zoo3's ``ExperimentManager`` calling the sampler.

    rl-zoo3 passes the sampler no handle to them, so it is found on the call stack; a study resumed with another
    policy than the one it was made with (``study.user_attrs["policy"]``, which rl-zoo3 records) is refused, as
    the trials of two heads in one study would make its best trial meaningless.

    :raises RuntimeError: outside rl-zoo3's objective (call :func:`sample_params` with the settings)
    :raises StudyRefused: for a study made with another policy
    """
    manager_class = getattr(sys.modules.get("rl_zoo3.exp_manager"), "ExperimentManager", None)
    frame = sys._getframe(1)
    while frame is not None:
        candidate = frame.f_locals.get("self")
        if manager_class is not None and isinstance(candidate, manager_class):
            break
        frame = frame.f_back  # type: ignore[assignment]
    if frame is None:
        raise RuntimeError(
            "sb3_paramact's samplers run inside rl-zoo3's objective (python -m rl_zoo3.train --optimize); "
            "elsewhere, call sb3_paramact.zoo.tuning.sample_params with the run's settings"
        )
    settings: dict[str, Any] = candidate._hyperparams  # rl-zoo3's preprocessed settings of the run
    recorded = trial.study.user_attrs.get("policy")
    if recorded is not None and recorded != str(settings.get("policy")):
        raise StudyRefused(
            f"the study {trial.study.study_name!r} was made with policy {recorded}, and this run's policy is "
            f"{settings.get('policy')}: give each policy its own --study-name"
        )
    return settings


def _refuse(trial: optuna.Trial, error: StudyRefused) -> NoReturn:
    """Fail ``trial``, print ``error`` as one line on stderr and exit with code 2, as a command line error.

    Raised on, the error would fail each trial with a traceback of Optuna's and another of rl-zoo3's.
    """
    trial.study.tell(trial, state=importlib.import_module("optuna.trial").TrialState.FAIL)
    print(f"sb3_paramact: error: {error}", file=sys.stderr)
    raise SystemExit(2)


def _head_sampler(algo: str, draw: Sampler) -> Sampler:
    def sample(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
        try:
            return sample_params(algo, draw, trial, n_actions, n_envs, additional_args, run_settings(trial))
        except StudyRefused as error:
            _refuse(trial, error)

    sample.__name__ = sample.__qualname__ = f"sample_{algo}_params_with_head"
    sample.__doc__ = f"rl-zoo3's search space of {algo}, with the head's for a head policy (sb3_paramact)."
    sample.__wrapped__ = draw  # type: ignore[attr-defined]
    setattr(sample, _MARK, True)
    return sample


def _head_converter(algo: str, convert: Converter) -> Converter:
    def converted(params: dict[str, Any]) -> dict[str, Any]:
        return convert_params(algo, params)

    converted.__name__ = converted.__qualname__ = f"convert_{algo}_params_with_head"
    converted.__wrapped__ = convert  # type: ignore[attr-defined]
    setattr(converted, _MARK, True)
    return converted


def install_samplers() -> list[str]:
    """Put this module's sampler and converter in rl-zoo3's tables for each algorithm that has a search space.

    The algorithms of :data:`~sb3_paramact.algorithms.ALGORITHMS` (the CAPS ones take their base algorithm's space)
    and those of :data:`OWN_SPACES`. Installing again changes nothing.

    :return: The algorithm names installed
    :raises ModuleNotFoundError: without rl-zoo3 (the ``zoo`` extra)
    """
    tables = importlib.import_module(_TABLES)
    installed = []
    for algo in dict.fromkeys([*ALGORITHMS, *OWN_SPACES]):
        try:
            draw, convert = base_sampler(algo), base_converter(algo)
        except ValueError:
            continue
        if not getattr(tables.HYPERPARAMS_SAMPLER.get(algo), _MARK, False):
            tables.HYPERPARAMS_SAMPLER[algo] = _head_sampler(algo, draw)
        if not getattr(tables.HYPERPARAMS_CONVERTER.get(algo), _MARK, False):
            tables.HYPERPARAMS_CONVERTER[algo] = _head_converter(algo, convert)
        installed.append(algo)
    return installed
