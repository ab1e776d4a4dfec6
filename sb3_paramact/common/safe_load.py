"""Loading an SB3 model file of unknown origin without running code from it, and within limits.

An SB3 ``.zip`` holds, beside the weights, a JSON ``data`` file in which every setting that is not plain
JSON (the policy class, the spaces, schedules, ``policy_kwargs`` with classes in them, ...) is a
cloudpickle. ``TD3.load`` unpickles them, and unpickling can run any code the file's author chose. The
functions here never unpickle: they read

- the weights (``policy.pth``, ``*.optimizer.pth``, ``pytorch_variables.pth``) with
  ``torch.load(weights_only=True)``, which only rebuilds tensors and plain containers;
- from ``data``, only plain JSON values. The policy class is taken from its pickle's opcodes without running
  them, and only if the pickle is a bare reference to a class among the algorithm's registered policies
  (``algo.policy_aliases``: SB3's and this package's); ``policy_kwargs`` classes (activation, optimizer,
  features extractor) are taken from the text SB3 writes beside the pickle, and only if they are in
  :data:`KNOWN_CLASSES`. Anything else is refused with a ``ValueError``.

Nor do they let a file exhaust the machine: each member's size is checked against limits before it is
inflated (:mod:`sb3_paramact.common.model_zip`), the policy's size is counted on torch's meta device before
it is built, and the replay buffer's size is bounded. Every value the loader uses is checked, and weights
that are not finite are refused.

The spaces come from the env you pass (their shapes are checked against the file), and the settings that a
file holds only as pickles (``train_freq``, ``action_noise``, learning-rate schedules, ...) are not read:
pass them as keyword arguments, as to the algorithm's constructor.
"""

from __future__ import annotations

import base64
import copy
import inspect
import io
import math
import pickle
import pickletools
import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from operator import attrgetter
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_paramact._moved import current_module
from sb3_paramact.common.file_values import (
    MAX_BUFFER_SIZE,
    MAX_PARAMETERS,
    PLAIN_SETTINGS,  # noqa: F401  (re-exported: it was defined here)
    SETTING_RULES,  # noqa: F401  (re-exported beside it)
    check_plain,
    check_sizes,
    check_space,
    counters,
    file_settings,
    shown,
)
from sb3_paramact.common.model_zip import (
    MAX_COMPRESSION_RATIO,
    MAX_DATA_BYTES,
    MAX_MEMBER_BYTES,
    ModelZip,
    ZipLimits,
)
from sb3_paramact.common.sb3_compat import require

#: Classes that ``policy_kwargs`` may name (SB3 writes them as ``str(cls)`` beside the pickle).
KNOWN_CLASSES: tuple[type, ...] = (
    nn.ReLU,
    nn.Tanh,
    nn.ELU,
    nn.LeakyReLU,
    nn.SiLU,
    nn.GELU,
    nn.Mish,
    nn.Sigmoid,
    nn.Softplus,
    nn.Identity,
    th.optim.Adam,
    th.optim.AdamW,
    th.optim.SGD,
    th.optim.RMSprop,
    FlattenExtractor,
    NatureCNN,
    CombinedExtractor,
)
# A pickled class reference takes about a hundred characters.
_MAX_REFERENCE_CHARS = 4096


# Opcodes of a pickle that only names a global (``pickle.dumps(SomeClass)``): nothing is called.
_REFERENCE_OPCODES = frozenset(
    {"PROTO", "FRAME", "SHORT_BINUNICODE", "BINUNICODE", "UNICODE", "MEMOIZE", "STACK_GLOBAL", "GLOBAL", "STOP"}
)
_CLASS_TEXT = re.compile(r"^<class '([\w.]+)'>$")
_SB3_KEYS = (":type:", ":serialized:")


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


@contextmanager
def _naming(path: str | Path) -> Iterator[None]:
    """Make each ``ValueError`` raised inside name the file ``path``."""
    try:
        yield
    except ValueError as error:
        if str(path) in str(error):
            raise
        raise ValueError(f"{path}: {error}") from error


def _global_reference(entry: Any, key: str) -> tuple[str, str]:
    """``(module, name)`` of a pickled ``entry`` that only references a global; ``ValueError`` for any other pickle."""
    if not isinstance(entry, dict) or not isinstance(entry.get(":serialized:"), str):
        raise ValueError(f"the file's {key!r} is not a pickled class reference")
    if len(entry[":serialized:"]) > _MAX_REFERENCE_CHARS:
        raise ValueError(
            f"refusing the file: its {key!r} is a pickle of {len(entry[':serialized:']):,} characters, "
            "longer than a class reference; loading it with SB3 would run it"
        )
    try:  # genops only decodes the opcodes; nothing is run
        operations = list(pickletools.genops(base64.b64decode(entry[":serialized:"])))
    except Exception as error:
        raise ValueError(f"the file's {key!r} is not a valid pickle") from error
    strings: list[str] = []
    reference: tuple[str, str] | None = None
    for opcode, argument, _ in operations:
        if opcode.name not in _REFERENCE_OPCODES:
            raise ValueError(
                f"refusing the file: its {key!r} is a pickle that does more than name a class "
                f"(opcode {opcode.name}); loading it with SB3 would run that code"
            )
        if opcode.name in {"SHORT_BINUNICODE", "BINUNICODE", "UNICODE"}:
            strings.append(str(argument))
        elif opcode.name == "STACK_GLOBAL" and len(strings) >= 2:
            reference = (strings[-2], strings[-1])
        elif opcode.name == "GLOBAL":
            module, _, name = str(argument).partition(" ")
            reference = (module, name)
    if reference is None:
        raise ValueError(f"the file's {key!r} does not name a class")
    return reference


def _policy_class(data: dict[str, Any], algo: type[BaseAlgorithm]) -> type:
    module, name = _global_reference(data.get("policy_class"), "policy_class")
    module = current_module(module)  # a file saved by 0.1.0 or 0.2.0 names the flat layout's modules
    known = {(cls.__module__, cls.__qualname__): cls for cls in algo.policy_aliases.values()}
    if (module, name) not in known:
        names = sorted(f"{m}.{n}" for m, n in known)
        raise ValueError(
            f"refusing the file: its policy class {module}.{name} is not one of the policies registered on "
            f"{algo.__name__}: {names}"
        )
    return known[(module, name)]


def _known_class(text: str, key: str) -> type:
    by_text = {str(cls): cls for cls in KNOWN_CLASSES}
    if text not in by_text:
        allowed = sorted(f"{cls.__module__}.{cls.__qualname__}" for cls in KNOWN_CLASSES)
        raise ValueError(f"refusing the file: policy_kwargs[{key!r}] is {text}, not one of the known classes {allowed}")
    return by_text[text]


def _policy_kwargs(entry: Any, max_parameters: int) -> dict[str, Any]:
    """The file's ``policy_kwargs``: plain JSON of finite numbers as it is, classes only from :data:`KNOWN_CLASSES`."""
    if entry is None:
        return {}
    if not isinstance(entry, dict):
        raise ValueError(f"the file's policy_kwargs must be a dict, got {shown(entry)}")
    kwargs: dict[str, Any] = {}
    for key, value in entry.items():
        if key in _SB3_KEYS:
            continue
        text = _CLASS_TEXT.match(value) if isinstance(value, str) else None
        if text is not None:
            kwargs[key] = _known_class(value, key)
        else:
            check_plain(value, f"policy_kwargs[{key!r}]")
            kwargs[key] = value
    check_sizes(kwargs, max_parameters)
    return kwargs


def weights_only_reason(error: BaseException) -> str:
    """The one line of ``torch.load(weights_only=True)``'s refusal that names what the file holds.

    :param error: The error ``torch.load`` raised
    """
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    reason = next((line for line in lines if line.startswith("WeightsUnpickler error:")), lines[0] if lines else "")
    return reason.removeprefix("WeightsUnpickler error:").strip().split(". ")[0].rstrip(".")


def _torch_load(blob: bytes, device: th.device, name: str = "the weights") -> Any:
    try:
        return th.load(io.BytesIO(blob), map_location=device, weights_only=True)
    except pickle.UnpicklingError as error:
        raise ValueError(
            f"torch.load(weights_only=True) refuses {name}: it holds more than tensors ({weights_only_reason(error)})"
        ) from None
    except Exception as error:  # a damaged torch file raises anything from RuntimeError to EOFError
        raise ValueError(f"torch.load(weights_only=True) cannot read {name}: {_first_line(error)}") from None


def _check_finite(value: Any, member: str, path: str | Path) -> None:
    """Refuse a NaN or an infinity in the tensors and numbers of ``value``, naming the entry that holds it."""
    pending: list[tuple[str, Any]] = [("", value)]
    while pending:
        name, item = pending.pop()
        if isinstance(item, th.Tensor):
            finite = not (item.is_floating_point() or item.is_complex()) or bool(th.isfinite(item).all())
        else:
            finite = not isinstance(item, float) or math.isfinite(item)
        if not finite:
            raise ValueError(f"{path}: {member}'s {name.lstrip('.') or 'value'} holds NaN or infinite values")
        if isinstance(item, dict):
            pending.extend((f"{name}.{key}", entry) for key, entry in item.items())
        elif isinstance(item, list | tuple):
            pending.extend((f"{name}[{index}]", entry) for index, entry in enumerate(item))


def _weights(archive: ModelZip, name: str, device: th.device) -> Any:
    """The object saved in ``{name}.pth``, read within the archive's limits, with finite values only."""
    member = f"{name}.pth"
    value = _torch_load(archive.torch_blob(member), device, f"{member} of {archive.path}")
    _check_finite(value, member, archive.path)
    return value


def _load_optimizer_state(optimizer: th.optim.Optimizer, state: Any) -> str | None:
    """Load ``state`` into ``optimizer``; why it does not fit (``optimizer`` then unchanged), or ``None``."""
    before = copy.deepcopy(optimizer.state_dict())
    try:
        optimizer.load_state_dict(state)
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as error:
        return str(error)
    for group in optimizer.param_groups:
        for parameter in group["params"]:
            entries = optimizer.state.get(parameter, {})
            for key, value in entries.items() if isinstance(entries, dict) else ():
                if isinstance(value, th.Tensor) and value.dim() > 0 and value.shape != parameter.shape:
                    optimizer.load_state_dict(before)
                    return f"its {key} has shape {tuple(value.shape)} for a parameter of shape {tuple(parameter.shape)}"
    return None


def stored_policy_reference(path: str | Path) -> tuple[str, str]:
    """``(module, qualname)`` of the policy class an SB3 file names, read off its pickle's opcodes (nothing is run).

    :param path: The ``.zip`` file (read within the default :class:`~sb3_paramact.common.model_zip.ZipLimits`)
    :raises ValueError: if the file is not an SB3 model or its policy class is more than a class reference
    """
    with ModelZip(path) as archive:
        data = archive.data()
    return _global_reference(data.get("policy_class"), "policy_class")


def file_algorithms(path: str | Path, algorithms: dict[str, type[BaseAlgorithm]]) -> list[str]:
    """The names in ``algorithms`` whose registered policies (``policy_aliases``) include the file's policy class.

    Read without unpickling (:func:`stored_policy_reference`). Empty when the class is none of them (a
    custom policy) or the file does not name a class plainly: the caller cannot tell the file's algorithm.

    :param path: The ``.zip`` file
    :param algorithms: Algorithm name -> class, e.g. ``{"td3": TD3, "sac": SAC}``
    """
    try:
        reference = stored_policy_reference(path)
    except (ValueError, OSError):
        return []
    return [
        name
        for name, algo in algorithms.items()
        if reference in {(cls.__module__, cls.__qualname__) for cls in algo.policy_aliases.values()}
    ]


def load_weights(
    path: str | Path, model: BaseAlgorithm, *, optimizers: bool = True, limits: ZipLimits | None = None
) -> list[str]:
    """Load the weights of an SB3 file into ``model``, reading them with ``torch.load(weights_only=True)`` only.

    ``model`` must have the same architecture as the saved one (the policy's ``state_dict`` must match
    exactly). An optimizer state that does not fit ``model``'s optimizer is skipped with a warning (e.g. the
    smaller actor optimizer of a file saved by sb3-paramact up to commit ac0c874 while ``freeze_trunk`` was on).

    :param path: The ``.zip`` file
    :param model: A freshly built model to load into
    :param optimizers: Also load the optimizers' states (and the PyTorch variables, such as SAC's entropy
        coefficient) when they fit
    :param limits: What reading the file may inflate (default: :class:`~sb3_paramact.common.model_zip.ZipLimits`)
    :return: The names of the optimizer states that were skipped
    :raises ValueError: if the file has no policy weights, they do not fit ``model``'s policy, or a member is
        over ``limits`` or holds NaN or infinite values
    """
    with ModelZip(path, limits) as archive:
        names = set(archive.names())
        if "policy.pth" not in names:
            raise ValueError(f"{path} has no policy weights (policy.pth)")
        device = model.device
        state = _weights(archive, "policy", device)
        if not isinstance(state, dict) or not all(isinstance(value, th.Tensor) for value in state.values()):
            raise ValueError(f"the policy weights in {path} are not a state dict of tensors")
        try:
            model.policy.load_state_dict(state)
        except RuntimeError as error:
            raise ValueError(
                f"the policy weights in {path} do not fit {type(model.policy).__name__}: {error}"
            ) from error
        skipped: list[str] = []
        if not optimizers:
            return skipped
        for name in model.get_parameters():
            if name == "policy" or f"{name}.pth" not in names:
                continue
            optimizer = attrgetter(name)(model)  # a name SB3 itself lists for this model, not one from the file
            reason = _load_optimizer_state(optimizer, _weights(archive, name, device))  # a refusal is an error
            if reason is not None:
                skipped.append(name)
                warnings.warn(
                    f"{path}: the saved {name} does not fit the model's optimizer ({reason}); it starts afresh",
                    stacklevel=2,
                )
        variables = _weights(archive, "pytorch_variables", device) if "pytorch_variables.pth" in names else {}
    for name, value in variables.items() if isinstance(variables, dict) else ():
        current = getattr(model, name, None) if str(name).isidentifier() else None
        if isinstance(current, th.Tensor) and isinstance(value, th.Tensor) and current.shape == value.shape:
            with th.no_grad():
                current.copy_(value)
    return skipped


def _dry_parameter_count(model: BaseAlgorithm) -> int:
    """How many values the state of the policy that ``model`` is about to build holds.

    Counted on torch's meta device, whose tensors have shapes but no storage: nothing is allocated.
    """
    policy_class = model.policy_class
    # SB3 moves each part to the policy's device, which is the CPU until it has parameters.
    dry = type(policy_class.__name__, (policy_class,), {"device": property(lambda _: th.device("meta"))})
    spaces = copy.deepcopy((model.observation_space, model.action_space))  # building may sample them (NatureCNN)
    with th.device("meta"):
        policy = dry(*spaces, FloatSchedule(model.learning_rate), **model.policy_kwargs)
    return sum(tensor.numel() for tensor in policy.state_dict().values())


def _build(
    algo: type[BaseAlgorithm],
    policy_class: type,
    env: gym.Env | VecEnv | str,
    settings: dict[str, Any],
    data: dict[str, Any],
    max_parameters: int,
) -> BaseAlgorithm:
    """A fresh ``algo`` model of the file's settings, its policy counted before it is built."""
    try:
        # Without the policy and replay buffer, as BaseAlgorithm.load builds (every SB3 algorithm takes it).
        model = algo(policy_class, env, **{**settings, "_init_setup_model": False})
    except AssertionError as error:
        raise ValueError(
            f"cannot build a {algo.__name__} model for this env from the file's settings: {error}"
        ) from error
    check_space(data, "observation_space", model.observation_space)
    check_space(data, "action_space", model.action_space)
    try:
        count = _dry_parameter_count(model)
    except Exception as error:  # a policy built from a file's settings can fail in any way
        raise ValueError(
            f"cannot build a {policy_class.__name__} from policy_kwargs {shown(model.policy_kwargs)}: "
            f"{_first_line(error)}"
        ) from error
    if count > max_parameters:
        raise ValueError(
            f"the file's policy_kwargs {shown(model.policy_kwargs)} make a {policy_class.__name__} of {count:,} "
            f"parameters, over max_parameters={max_parameters:,}; pass a larger max_parameters if you trust the file"
        )
    try:
        require("BaseAlgorithm._setup_model")  # checks the member, which each algorithm overrides
        model._setup_model()
    except MemoryError:
        size = getattr(model, "buffer_size", "?")
        raise ValueError(
            f"a {algo.__name__} model with a replay buffer of buffer_size={size:,} does not fit in memory; "
            "pass a smaller buffer_size (1 to load for inference only)"
        ) from None
    except AssertionError as error:
        raise ValueError(f"cannot build a {algo.__name__} model from the file's settings: {error}") from error
    return model


def _check_limit(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def safe_load(
    path: str | Path,
    algo: type[BaseAlgorithm],
    env: gym.Env | VecEnv | str,
    *,
    device: th.device | str = "auto",
    max_member_bytes: int = MAX_MEMBER_BYTES,
    max_data_bytes: int = MAX_DATA_BYTES,
    max_compression_ratio: float = MAX_COMPRESSION_RATIO,
    max_parameters: int = MAX_PARAMETERS,
    max_buffer_size: int = MAX_BUFFER_SIZE,
    **kwargs: Any,
) -> BaseAlgorithm:
    """Build a fresh ``algo`` model from an SB3 file's plain settings and load its weights, running no code from it.

    The policy class must be one of ``algo.policy_aliases`` (import ``sb3_paramact`` first for this
    package's policies); ``policy_kwargs`` may name only :data:`KNOWN_CLASSES`; the hyperparameters in
    :data:`PLAIN_SETTINGS` are read when the file holds them as plain values (checked against
    :data:`SETTING_RULES`), and ``num_timesteps`` (with SB3's update count) is restored, so that
    ``learn(..., reset_num_timesteps=False)`` goes on from there. The limits bound what a file may make this
    process allocate; raise them for a large model you trust.

    :param path: The ``.zip`` file
    :param algo: The algorithm class, e.g. ``TD3``
    :param env: The environment (its spaces are used; their shapes must match the file's)
    :param device: Device for the model
    :param max_member_bytes: Largest uncompressed size of a member of the file (such as ``policy.pth``)
    :param max_data_bytes: Largest size of the JSON ``data`` member and of the pickle inside each ``.pth``
    :param max_compression_ratio: Largest ratio of a member's uncompressed to compressed size (over 1 MiB)
    :param max_parameters: Largest number of values in the policy the file declares (targets included)
    :param max_buffer_size: Largest ``buffer_size`` and ``batch_size`` taken from the file
    :param kwargs: Constructor arguments that override or add to the file's settings (``train_freq``,
        ``action_noise``, a learning-rate schedule, ``seed``, ``buffer_size=1`` to load for inference, ...);
        the file's value of a setting given here is not read
    :return: The model, with the saved policy (and, when they fit, optimizer) states
    :raises ValueError: naming the file, if it names an unknown policy class, an unknown class in
        ``policy_kwargs``, or anything that would need unpickling where a class is expected; if a value it
        holds is of the wrong type or out of range, a member or the policy is over a limit, a weight is not
        finite, or its spaces do not match ``env``
    """
    limits = ZipLimits(max_member_bytes, max_data_bytes, max_compression_ratio)
    _check_limit("max_parameters", max_parameters)
    _check_limit("max_buffer_size", max_buffer_size)
    with _naming(path):
        with ModelZip(path, limits) as archive:
            data = archive.data()
        policy_class = _policy_class(data, algo)
        settings = file_settings(data, inspect.signature(algo.__init__).parameters, kwargs, max_buffer_size)
        if "policy_kwargs" not in kwargs:
            settings["policy_kwargs"] = _policy_kwargs(data.get("policy_kwargs"), max_parameters)
        saved_counters = counters(data)
        model = _build(algo, policy_class, env, {**settings, **kwargs, "device": device}, data, max_parameters)
        load_weights(path, model, limits=limits)
    for counter, value in saved_counters.items():
        setattr(model, counter, value)
    return model
