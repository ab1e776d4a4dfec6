"""Loading an SB3 model file of unknown origin without running code from it.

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

The spaces come from the env you pass (their shapes are checked against the file), and the settings that a
file holds only as pickles (``train_freq``, ``action_noise``, learning-rate schedules, ...) are not read:
pass them as keyword arguments, as to the algorithm's constructor.
"""

from __future__ import annotations

import base64
import inspect
import io
import json
import pickle
import pickletools
import re
import warnings
import zipfile
from operator import attrgetter
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_paramact._moved import current_module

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
#: Constructor settings read from ``data`` when they are plain numbers, strings or booleans.
PLAIN_SETTINGS: tuple[str, ...] = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "tau",
    "gamma",
    "gradient_steps",
    "policy_delay",
    "target_policy_noise",
    "target_noise_clip",
    "ent_coef",
    "target_update_interval",
    "target_entropy",
    "use_sde",
    "sde_sample_freq",
    "use_sde_at_warmup",
    "top_quantiles_to_drop_per_net",
)
# Opcodes of a pickle that only names a global (``pickle.dumps(SomeClass)``): nothing is called.
_REFERENCE_OPCODES = frozenset(
    {"PROTO", "FRAME", "SHORT_BINUNICODE", "BINUNICODE", "UNICODE", "MEMOIZE", "STACK_GLOBAL", "GLOBAL", "STOP"}
)
_CLASS_TEXT = re.compile(r"^<class '([\w.]+)'>$")
_SB3_KEYS = (":type:", ":serialized:")


def _is_plain(value: Any) -> bool:
    """Whether ``value`` is JSON that SB3 wrote as it is (not a pickle wrapper)."""
    if isinstance(value, dict):
        return ":serialized:" not in value and all(_is_plain(v) for v in value.values())
    if isinstance(value, list):
        return all(_is_plain(v) for v in value)
    return value is None or isinstance(value, bool | int | float | str)


def _global_reference(entry: Any, key: str) -> tuple[str, str]:
    """``(module, name)`` of a pickled ``entry`` that only references a global; ``ValueError`` for any other pickle."""
    if not isinstance(entry, dict) or not isinstance(entry.get(":serialized:"), str):
        raise ValueError(f"the file's {key!r} is not a pickled class reference")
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


def _policy_kwargs(entry: Any) -> dict[str, Any]:
    """The file's ``policy_kwargs``: plain JSON as it is, classes only from :data:`KNOWN_CLASSES`."""
    if entry is None:
        return {}
    if not isinstance(entry, dict):
        raise ValueError(f"the file's policy_kwargs must be a dict, got {entry!r}")
    kwargs: dict[str, Any] = {}
    for key, value in entry.items():
        if key in _SB3_KEYS:
            continue
        text = _CLASS_TEXT.match(value) if isinstance(value, str) else None
        if text is not None:
            kwargs[key] = _known_class(value, key)
        elif _is_plain(value):
            kwargs[key] = value
        else:
            raise ValueError(f"refusing the file: policy_kwargs[{key!r}] is not plain JSON")
    return kwargs


def _check_space(data: dict[str, Any], key: str, space: gym.Space) -> None:
    entry = data.get(key)
    shape = entry.get("_shape") if isinstance(entry, dict) else None
    if shape is not None and tuple(shape) != tuple(space.shape or ()):
        raise ValueError(f"the file's {key} has shape {tuple(shape)}, the env's has {space.shape}")


def _read_zip(path: str | Path) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The ``data`` JSON (not unpickled) and the raw ``.pth`` members of an SB3 file."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            data = json.loads(archive.read("data").decode()) if "data" in names else {}
            tensors = {name[: -len(".pth")]: archive.read(name) for name in names if name.endswith(".pth")}
    except zipfile.BadZipFile as error:
        raise ValueError(f"{path} is not an SB3 model file (not a zip file)") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not an SB3 model file (its data is not a JSON object)")
    return data, tensors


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


def stored_policy_reference(path: str | Path) -> tuple[str, str]:
    """``(module, qualname)`` of the policy class an SB3 file names, read off its pickle's opcodes (nothing is run).

    :param path: The ``.zip`` file
    :raises ValueError: if the file is not an SB3 model or its policy class is more than a class reference
    """
    data, _ = _read_zip(path)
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


def load_weights(path: str | Path, model: BaseAlgorithm, *, optimizers: bool = True) -> list[str]:
    """Load the weights of an SB3 file into ``model``, reading them with ``torch.load(weights_only=True)`` only.

    ``model`` must have the same architecture as the saved one (the policy's ``state_dict`` must match
    exactly). An optimizer state that does not fit ``model``'s optimizer is skipped with a warning (e.g. the
    smaller actor optimizer of a file saved by sb3-paramact up to commit ac0c874 while ``freeze_trunk`` was on).

    :param path: The ``.zip`` file
    :param model: A freshly built model to load into
    :param optimizers: Also load the optimizers' states (and the PyTorch variables, such as SAC's entropy
        coefficient) when they fit
    :return: The names of the optimizer states that were skipped
    :raises ValueError: if the file has no policy weights or they do not fit ``model``'s policy
    """
    _, tensors = _read_zip(path)
    if "policy" not in tensors:
        raise ValueError(f"{path} has no policy weights (policy.pth)")
    device = model.device
    state = _torch_load(tensors["policy"], device, f"policy.pth of {path}")
    try:
        model.policy.load_state_dict(state)
    except RuntimeError as error:
        raise ValueError(f"the policy weights in {path} do not fit {type(model.policy).__name__}: {error}") from error
    skipped: list[str] = []
    if not optimizers:
        return skipped
    for name in model.get_parameters():
        if name == "policy" or name not in tensors:
            continue
        optimizer = attrgetter(name)(model)  # a name SB3 itself lists for this model, not one from the file
        state = _torch_load(tensors[name], device, f"{name}.pth of {path}")  # a refusal is an error, not a misfit
        try:
            optimizer.load_state_dict(state)
        except (ValueError, KeyError) as error:
            skipped.append(name)
            warnings.warn(
                f"{path}: the saved {name} does not fit the model's optimizer ({error}); it starts afresh",
                stacklevel=2,
            )
    variables = (
        _torch_load(tensors["pytorch_variables"], device, f"pytorch_variables.pth of {path}")
        if "pytorch_variables" in tensors
        else {}
    )
    for name, value in (variables or {}).items():
        current = getattr(model, name, None) if str(name).isidentifier() else None
        if isinstance(current, th.Tensor) and isinstance(value, th.Tensor) and current.shape == value.shape:
            with th.no_grad():
                current.copy_(value)
    return skipped


def safe_load(
    path: str | Path,
    algo: type[BaseAlgorithm],
    env: gym.Env | VecEnv | str,
    *,
    device: th.device | str = "auto",
    **kwargs: Any,
) -> BaseAlgorithm:
    """Build a fresh ``algo`` model from an SB3 file's plain settings and load its weights, running no code from it.

    The policy class must be one of ``algo.policy_aliases`` (import ``sb3_paramact`` first for this
    package's policies); ``policy_kwargs`` may name only :data:`KNOWN_CLASSES`; the hyperparameters in
    :data:`PLAIN_SETTINGS` are read when the file holds them as plain values, and ``num_timesteps`` (with
    SB3's update count) is restored, so that ``learn(..., reset_num_timesteps=False)`` goes on from there.

    :param path: The ``.zip`` file
    :param algo: The algorithm class, e.g. ``TD3``
    :param env: The environment (its spaces are used; their shapes must match the file's)
    :param device: Device for the model
    :param kwargs: Constructor arguments that override or add to the file's settings (``train_freq``,
        ``action_noise``, a learning-rate schedule, ``seed``, ...)
    :return: The model, with the saved policy (and, when they fit, optimizer) states
    :raises ValueError: if the file names an unknown policy class, an unknown class in ``policy_kwargs``, or
        anything that would need unpickling where a class is expected, or its spaces do not match ``env``
    """
    data, _ = _read_zip(path)
    policy_class = _policy_class(data, algo)
    accepted = inspect.signature(algo.__init__).parameters
    settings: dict[str, Any] = {
        key: data[key]
        for key in PLAIN_SETTINGS
        if key in accepted and key in data and isinstance(data[key], bool | int | float | str)
    }
    settings["policy_kwargs"] = _policy_kwargs(data.get("policy_kwargs"))
    settings.update(kwargs)
    model = algo(policy_class, env, device=device, **settings)
    _check_space(data, "observation_space", model.observation_space)
    _check_space(data, "action_space", model.action_space)
    load_weights(path, model)
    for counter in ("num_timesteps", "_n_updates"):
        if isinstance(data.get(counter), int):
            setattr(model, counter, data[counter])
    return model
