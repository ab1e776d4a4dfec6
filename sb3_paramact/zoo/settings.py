"""The settings of a model in rl-zoo3's form: each key and value checked once, into :class:`Settings`.

The checks rl-zoo3 leaves to the algorithm (types, ranges, ``policy_kwargs``, callbacks) done before anything is
built, with the key and the allowed values named. It must not import ``rl_zoo3``.
"""

from __future__ import annotations

import ast
import copy
import importlib
import inspect
import math
from collections.abc import Collection
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

from sb3_paramact.algorithms import ALGORITHMS, PACKAGED_ALGORITHMS, algorithm_classes, caps_algorithm_of
from sb3_paramact.caps import check_caps_arguments
from sb3_paramact.heads.policy import check_net_arch

#: Algorithm name -> class (an ``OffPolicyAlgorithm``) of the algorithms with a YAML file in ``hyperparams/``;
#: ``tqc`` and ``crossq`` (sb3-contrib's) only with sb3-contrib. From the one table,
#: :data:`sb3_paramact.algorithms.ALGORITHMS`.
#: Typed ``Any`` because callers use the members of each family (TD3's ``actor_target``, SAC's ``ent_coef``).
ALGO_CLASSES: dict[str, type[Any]] = algorithm_classes(PACKAGED_ALGORITHMS)


KNOWN_ALGOS: tuple[str, ...] = tuple(ALGO_CLASSES)


CAPS_ALGO_OF: dict[str, str] = caps_algorithm_of()


"""The registry name of each base algorithm's CAPS version (same entries plus the ``caps_*`` keys)."""


NOISE_TYPES: tuple[str, ...] = ("normal", "ornstein-uhlenbeck")


# rl-zoo3 keys that describe the run or the environment, not the model: build_model ignores them.
ZOO_ONLY_KEYS: frozenset[str] = frozenset(
    {
        "n_timesteps",
        "callback",
        "n_envs",
        "normalize",
        "env_wrapper",
        "vec_env_wrapper",
        "frame_stack",
        "env_kwargs",
        "monitor_kwargs",
    }
)


#: rl-zoo3 keys that wrap or vectorise the environment (rl-zoo3's ExperimentManager applies them). build_model
#: does not, so the experiment commands refuse them unless they are off (see :func:`refuse_unapplied`).
ENV_WRAPPING_KEYS: tuple[str, ...] = (
    "n_envs",
    "normalize",
    "env_wrapper",
    "vec_env_wrapper",
    "frame_stack",
    "monitor_kwargs",
)


# rl-zoo3 keys that build_model turns into the model's ``action_noise``.
NOISE_KEYS: frozenset[str] = frozenset({"noise_type", "noise_std"})


# Constructor arguments that are not settings: given by the variant, the env, or build_model's own arguments.
_NOT_SETTINGS: dict[str, str] = {
    "self": "",
    "env": "pass the environment to build_model",
    "action_noise": "use noise_type and noise_std",
    "_init_setup_model": "",
    "seed": "pass seed to build_model (rl-zoo3: --seed)",
    "tensorboard_log": "pass tensorboard_log to build_model (rl-zoo3: -tb)",
    "verbose": "pass verbose to build_model (rl-zoo3: --verbose)",
    "device": "pass device to build_model (rl-zoo3: --device)",
}


# Names a zoo-style ``policy_kwargs`` string may use, as in rl-zoo3 (which ``eval``s it with these in scope).
_SAFE_ROOTS: dict[str, Any] = {"nn": nn, "th": th, "np": np}


_POLICY_ARGS_NOT_KWARGS = ("self", "observation_space", "action_space", "lr_schedule")


def _check_algo(algo: str) -> str:
    if algo not in KNOWN_ALGOS:
        raise ValueError(f"algo must be one of {KNOWN_ALGOS}, got {algo!r}")
    return algo


def allowed_keys(algo: str) -> frozenset[str]:
    """Return the setting names valid for ``algo``: its constructor arguments and rl-zoo3's own keys.

    :param algo: One of :data:`KNOWN_ALGOS`
    """
    names = _constructor_args(ALGO_CLASSES[_check_algo(algo)])
    return frozenset(name for name in names if name not in _NOT_SETTINGS) | ZOO_ONLY_KEYS | NOISE_KEYS


def _constructor_args(klass: type) -> set[str]:
    """Named ``__init__`` arguments of ``klass``, following ``**kwargs`` passed on to the parents (as CAPS's do)."""
    names: set[str] = set()
    for parent in klass.__mro__:
        if "__init__" not in vars(parent):
            continue
        params = inspect.signature(parent.__init__).parameters  # type: ignore[misc]
        names |= {p.name for p in params.values() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
            break
    return names


def _check_keys(algo: str, keys: list[str], what: str) -> None:
    allowed = allowed_keys(algo)
    for key in keys:
        if _NOT_SETTINGS.get(key):
            raise ValueError(f"{what} {key!r} is not a setting of {algo}: {_NOT_SETTINGS[key]}")
    unknown = sorted(key for key in keys if key not in allowed)
    if unknown:
        caps_keys = not ALGORITHMS[algo].caps and any(key.startswith("caps_") for key in unknown)
        hint = f" (CAPS settings need algo 'caps_{algo}')" if caps_keys else ""
        raise ValueError(f"unknown {what}(s) {unknown} for {algo}{hint}; allowed: {sorted(allowed)}")


def _is_off(key: str, value: Any) -> bool:
    """Whether an :data:`ENV_WRAPPING_KEYS` value asks for nothing: one env, or a value rl-zoo3 reads as false."""
    if key == "n_envs":
        return _is_int(value) and value == 1
    return value is None or value is False or (isinstance(value, dict) and not value)


def refuse_unapplied(settings: dict[str, Any], source: str, applied: Collection[str] = ()) -> None:
    """Refuse every :data:`ENV_WRAPPING_KEYS` entry of ``settings`` that is on but not in ``applied``.

    A run of such settings would train without the wrapper while its record claims it.

    :param settings: rl-zoo3-style settings (an override or a registry entry)
    :param source: Where they come from, for the message (e.g. ``"--set"``)
    :param applied: The wrapping keys the caller does apply
    :raises ValueError: naming the first key and what to do instead
    """
    for key in ENV_WRAPPING_KEYS:
        if key in settings and key not in applied and not _is_off(key, settings[key]):
            off = "1" if key == "n_envs" else "false" if key == "normalize" else "null"
            raise ValueError(
                f"{source} {key}={settings[key]!r} is an rl-zoo3 setting that this command does not apply (its runs "
                f"train on one unwrapped env, and a record must not claim it); remove it or set it to {off}, or "
                "train with rl-zoo3 (sb3-paramact zoo train) to use it"
            )


def parse_policy_kwargs(text: str, name: str = "policy_kwargs") -> dict[str, Any]:
    """Parse a zoo-style ``policy_kwargs`` string such as ``"dict(net_arch=[400, 300], activation_fn=nn.ReLU)"``.

    Only literals, ``dict(...)`` with keyword arguments and attributes of ``nn``, ``th`` and ``np`` naming a
    class are accepted; nothing is evaluated.

    :param text: The string, as rl-zoo3 would ``eval`` it
    :param name: The setting it is, for the messages (``replay_buffer_kwargs`` takes the same form)
    :raises ValueError: if the string is anything else or not a mapping
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ValueError(f"{name} {text!r} is not a valid expression: {error.msg}") from error
    try:
        value = _safe_value(tree.body, text)
    except ValueError as error:
        raise ValueError(str(error).replace("policy_kwargs", name, 1)) from None
    if not isinstance(value, dict):
        raise ValueError(f"{name} must describe a mapping, got {text!r}")
    return value


def _safe_value(node: ast.expr, text: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        operand = _safe_value(node.operand, text)
        if isinstance(operand, (int, float)) and not isinstance(operand, bool):
            return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_safe_value(item, text) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and all(key is not None for key in node.keys):
        return {_safe_value(key, text): _safe_value(value, text) for key, value in zip(node.keys, node.values)}  # type: ignore[arg-type]
    if (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "dict"
        and not node.args
        and all(keyword.arg is not None for keyword in node.keywords)
    ):
        return {keyword.arg: _safe_value(keyword.value, text) for keyword in node.keywords}
    if isinstance(node, ast.Attribute):
        parts: list[str] = []
        inner: ast.expr = node
        while isinstance(inner, ast.Attribute):
            parts.insert(0, inner.attr)
            inner = inner.value
        if isinstance(inner, ast.Name) and inner.id in _SAFE_ROOTS and not any(p.startswith("_") for p in parts):
            obj = _SAFE_ROOTS[inner.id]
            for part in parts:
                obj = getattr(obj, part, None)
            if isinstance(obj, type):
                return obj
    raise ValueError(
        f"policy_kwargs {text!r}: {ast.unparse(node)!r} is not allowed; use literals, dict(...), "
        "and classes of nn, th or np (e.g. nn.ReLU)"
    )


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _check_int(settings: dict[str, Any], key: str, minimum: int, *extra: int) -> None:
    """Check ``settings[key]`` and make it an ``int``; a whole float such as ``1e6`` (as users write it) counts."""
    if key in settings:
        value = settings[key]
        whole = _is_int(value) or (_is_number(value) and math.isfinite(value) and float(value).is_integer())
        if not whole or (value < minimum and value not in extra):
            allowed = f"an int >= {minimum}" + "".join(f" or {v}" for v in extra)
            raise ValueError(f"{key} must be {allowed}, got {value!r}")
        settings[key] = int(value)


def _check_fraction(settings: dict[str, Any], key: str) -> None:
    if key in settings:
        value = settings[key]
        if not _is_number(value) or not 0.0 < float(value) <= 1.0:
            raise ValueError(f"{key} must be a number in (0, 1], got {value!r}")


def _check_learning_rate(value: Any) -> None:
    if _is_number(value) and math.isfinite(value) and value > 0:
        return
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            if float(value[len("lin_") :]) > 0:
                return
        except ValueError:
            pass
    raise ValueError(f"learning_rate must be a positive number or rl-zoo3's 'lin_<initial value>', got {value!r}")


def _check_train_freq(value: Any) -> None:
    if _is_int(value) and value > 0:
        return
    if (
        isinstance(value, (list, tuple))
        and len(value) == 2
        and _is_int(value[0])
        and value[0] > 0
        and value[1] in ("step", "episode")
    ):
        return
    raise ValueError(f"train_freq must be a positive int or [n, 'step' | 'episode'], got {value!r}")


def _check_ent_coef(value: Any) -> None:
    if _is_number(value) and math.isfinite(value) and value > 0:
        return
    if value == "auto":
        return
    if isinstance(value, str) and value.startswith("auto_"):
        try:
            if float(value[len("auto_") :]) > 0:
                return
        except ValueError:
            pass
    raise ValueError(f"ent_coef must be a positive number, 'auto' or 'auto_<initial value>', got {value!r}")


def _check_bool(settings: dict[str, Any], key: str) -> None:
    if key in settings and not isinstance(settings[key], bool):
        raise ValueError(f"{key} must be true or false, got {settings[key]!r}")


def _check_noise(settings: dict[str, Any]) -> None:
    if "noise_std" in settings and "noise_type" not in settings:
        raise ValueError(f"noise_std is set but noise_type is not; set noise_type to one of {NOISE_TYPES}")
    noise_type = settings.get("noise_type")
    if noise_type is None:
        return
    if noise_type not in NOISE_TYPES:
        raise ValueError(f"noise_type must be one of {NOISE_TYPES} or None, got {noise_type!r}")
    noise_std: Any = settings.get("noise_std")
    if not _is_number(noise_std) or not math.isfinite(noise_std) or noise_std < 0:
        raise ValueError(f"noise_type {noise_type!r} needs noise_std, a number >= 0, got {noise_std!r}")


def _check_callback(value: Any) -> None:
    if value is None:
        return
    for entry in value if isinstance(value, list) else [value]:
        if isinstance(entry, (str, BaseCallback)):
            continue
        if (
            isinstance(entry, dict)
            and len(entry) == 1
            and isinstance(next(iter(entry)), str)
            and isinstance(next(iter(entry.values())), (dict, type(None)))
        ):
            continue
        raise ValueError(
            "callback must be a dotted class path or a list of paths and {dotted.Class: {kwargs}} mappings, "
            f"got {value!r}"
        )


def _replay_buffers() -> dict[str, type]:
    """SB3's replay buffers by class name, as rl-zoo3's YAML names them (``replay_buffer_class: HerReplayBuffer``)."""
    from stable_baselines3 import her
    from stable_baselines3.common import buffers

    return {
        name: found
        for module in (buffers, her)
        for name, found in vars(module).items()
        if isinstance(found, type) and issubclass(found, buffers.ReplayBuffer)
    }


def replay_buffer_class(value: Any) -> type | None:
    """``replay_buffer_class`` as the class it names: a class, one of SB3's buffer names, or a dotted class path.

    :param value: The setting's value (None: SB3's default buffer)
    :raises ValueError: for a value that names no class, or a class that is not an SB3 ``ReplayBuffer``
    """
    from stable_baselines3.common.buffers import ReplayBuffer

    known = _replay_buffers()
    if value is None or isinstance(value, type):
        found = value
    elif isinstance(value, str) and value in known:
        found = known[value]
    elif isinstance(value, str) and "." in value:
        try:
            found = _import_dotted(value, "replay_buffer_class")
        except TypeError as error:
            raise ValueError(str(error)) from None
    else:
        raise ValueError(f"replay_buffer_class must be one of {sorted(known)} or a dotted class path, got {value!r}")
    if found is not None and not issubclass(found, ReplayBuffer):
        raise ValueError(f"replay_buffer_class must be a subclass of SB3's ReplayBuffer, got {found.__qualname__}")
    return found


def _check_replay_buffer(settings: dict[str, Any]) -> None:
    """Check ``replay_buffer_class`` (kept as given; :func:`replay_buffer_class` resolves it) and parse a
    ``replay_buffer_kwargs`` string as rl-zoo3 reads it."""
    replay_buffer_class(settings.get("replay_buffer_class"))
    kwargs = settings.get("replay_buffer_kwargs")
    if isinstance(kwargs, str):
        settings["replay_buffer_kwargs"] = kwargs = parse_policy_kwargs(kwargs, "replay_buffer_kwargs")
    if kwargs is not None and not isinstance(kwargs, dict):
        raise ValueError(f"replay_buffer_kwargs must be a mapping such as {{n_sampled_goal: 4}}, got {kwargs!r}")


def _policy_class(algo: str, policy: Any) -> type:
    if isinstance(policy, type):
        return policy
    if not isinstance(policy, str):
        raise TypeError(f"policy must be a policy name or a dotted class path, got {policy!r}")
    aliases = ALGO_CLASSES[algo].policy_aliases
    if policy in aliases:
        return aliases[policy]
    if "." in policy:
        return _import_dotted(policy, "policy")
    raise ValueError(f"policy must be one of {sorted(aliases)} or a dotted class path, got {policy!r}")


def _import_dotted(path: str, what: str) -> type:
    module_name, _, class_name = path.rpartition(".")
    try:
        found = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError, ValueError) as error:
        raise ValueError(f"{what} {path!r} cannot be imported: {error}") from error
    if not isinstance(found, type):
        raise TypeError(f"{what} {path!r} is not a class")
    return found


def _accepted_kwargs(policy_class: type) -> set[str] | None:
    """Named constructor arguments of ``policy_class``, following ``**kwargs`` passed on to the parents.

    None if the chain ends in ``**kwargs``, so that any name may be accepted.
    """
    names: set[str] = set()
    for klass in policy_class.__mro__:
        if klass is object:
            return None
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(klass.__init__).parameters  # type: ignore[misc]
        names |= {p.name for p in params.values() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
            return names - set(_POLICY_ARGS_NOT_KWARGS)
    return None


def _check_net_arch(value: Any) -> None:
    """SB3's off-policy ``net_arch``, checked as the head policies check it (``heads.policy.check_net_arch``)."""
    try:
        check_net_arch(value)
    except ValueError as error:
        raise ValueError(f"policy_kwargs {error}") from None


def _check_policy_kwargs(algo: str, policy: Any, policy_kwargs: Any) -> dict[str, Any]:
    if isinstance(policy_kwargs, str):
        policy_kwargs = parse_policy_kwargs(policy_kwargs)
    if not isinstance(policy_kwargs, dict):
        raise TypeError(f"policy_kwargs must be a mapping or a zoo-style 'dict(...)' string, got {policy_kwargs!r}")
    policy_kwargs = {key: _class_name_to_class(key, value) for key, value in policy_kwargs.items()}
    if "net_arch" in policy_kwargs:
        _check_net_arch(policy_kwargs["net_arch"])
    policy_class = _policy_class(algo, policy)
    accepted = _accepted_kwargs(policy_class)
    unknown = sorted(key for key in policy_kwargs if accepted is not None and key not in accepted)
    if unknown:
        raise ValueError(
            f"policy_kwargs {unknown} are not accepted by {policy_class.__name__}; accepted: {sorted(accepted or ())}"
        )
    return policy_kwargs


def _class_name_to_class(key: str, value: Any) -> Any:
    """``"nn.Tanh"`` (as YAML or ``--set`` give it) -> ``nn.Tanh``, by the rule of :func:`parse_policy_kwargs`."""
    if not (isinstance(value, str) and value.split(".", 1)[0] in _SAFE_ROOTS and "." in value):
        return value
    try:
        node = ast.parse(value.strip(), mode="eval").body
    except SyntaxError:
        return value
    try:
        return _safe_value(node, value)
    except ValueError:
        raise ValueError(
            f"policy_kwargs {key}={value!r} names no class of nn, th or np (e.g. nn.ReLU, th.optim.Adam)"
        ) from None


class Settings(dict[str, Any]):
    """rl-zoo3-style settings that :func:`validate_settings` checked for :attr:`algo`: a plain ``dict`` otherwise.

    Made only by :func:`validate_settings` (and so by :func:`load_hyperparams`); :func:`build_model` and
    :func:`check_buildable` take it as it is, without checking it again. Change a copy, never the object:
    a changed one is a plain dict to validate again (``validate_settings(algo, {**settings, key: value})``).
    """

    algo: str | None = None


def validated(algo: str, settings: dict[str, Any]) -> Settings:
    """``settings`` if :func:`validate_settings` already checked it for ``algo``, else that check's result."""
    if isinstance(settings, Settings) and settings.algo == algo:
        return settings
    return validate_settings(algo, settings)


def validate_settings(algo: str, settings: dict[str, Any]) -> Settings:
    """Check an rl-zoo3-style settings dict for ``algo`` and return a normalised deep copy.

    ``policy`` is required; ``n_timesteps`` becomes an int and a ``policy_kwargs`` string a dict; everything
    else is kept as given.

    :param algo: One of :data:`KNOWN_ALGOS`
    :param settings: The settings, e.g. an entry of the registry
    :raises ValueError: naming the first bad key or value
    """
    _check_algo(algo)
    if not isinstance(settings, dict):
        raise TypeError(f"settings must be a dict, got {type(settings).__name__}")
    settings = copy.deepcopy(settings)
    _check_keys(algo, list(settings), "setting")
    if "policy" not in settings:
        raise ValueError(f"settings for {algo} must contain 'policy'")
    if "n_timesteps" in settings:
        n_timesteps = settings["n_timesteps"]
        if not _is_number(n_timesteps) or not float(n_timesteps).is_integer() or n_timesteps <= 0:
            raise ValueError(f"n_timesteps must be a positive whole number, got {n_timesteps!r}")
        settings["n_timesteps"] = int(n_timesteps)
    if "learning_rate" in settings:
        _check_learning_rate(settings["learning_rate"])
    _check_int(settings, "buffer_size", 1)
    _check_int(settings, "learning_starts", 0)
    _check_int(settings, "batch_size", 1)
    _check_int(settings, "gradient_steps", 1, -1)
    _check_int(settings, "n_envs", 1)
    _check_int(settings, "policy_delay", 1)
    _check_int(settings, "target_update_interval", 1)
    _check_int(settings, "sde_sample_freq", -1)
    _check_int(settings, "top_quantiles_to_drop_per_net", 0)
    if "ent_coef" in settings:
        _check_ent_coef(settings["ent_coef"])
    _check_bool(settings, "use_sde")
    _check_bool(settings, "use_sde_at_warmup")
    _check_fraction(settings, "gamma")
    _check_fraction(settings, "tau")
    if "train_freq" in settings:
        _check_train_freq(settings["train_freq"])
    _check_noise(settings)
    _check_replay_buffer(settings)
    check_caps_arguments(settings)
    if "callback" in settings:
        _check_callback(settings["callback"])
    settings["policy_kwargs"] = _check_policy_kwargs(algo, settings["policy"], settings.get("policy_kwargs") or {})
    checked = Settings(settings)
    checked.algo = algo
    return checked
