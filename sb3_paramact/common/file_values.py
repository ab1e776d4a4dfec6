"""Checking the plain values that an SB3 file of unknown origin holds, before they reach a constructor.

:func:`sb3_paramact.common.safe_load.safe_load` takes from a file's ``data`` only the constructor settings
of :data:`SETTING_RULES`, the ``policy_kwargs``, the spaces' shapes and two counters; each is checked
here against its type and range, and a bad one is a ``ValueError`` that names the field.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

#: Default largest number of values in the policy a file may declare (its ``state_dict``, targets included).
MAX_PARAMETERS = 50_000_000
#: Default largest ``buffer_size`` (and ``batch_size``) taken from a file: ten times SB3's default.
MAX_BUFFER_SIZE = 10_000_000
# Bounds on what a file's policy_kwargs may nest or repeat, so that even counting its policy stays cheap.
_MAX_DEPTH = 32
_MAX_LAYERS = 100
_MAX_CRITICS = 100


def _number(value: float) -> str:
    """``value`` as a reader writes it: ``10,000,000``, ``0``, ``0.5``."""
    return f"{int(value):,}" if float(value).is_integer() else f"{value:g}"


def _auto_coefficient(text: str) -> bool:
    """Whether ``text`` is SAC's ``"auto"`` or ``"auto_<initial value>"`` with a positive value."""
    if text == "auto":
        return True
    try:
        return text.startswith("auto_") and 0 < float(text[len("auto_") :]) < math.inf
    except ValueError:
        return False


@dataclass(frozen=True)
class _Rule:
    """The values a constructor setting may take in a file.

    :param kind: ``bool``, ``int`` or ``float`` (a ``float`` setting takes an integer too)
    :param low: The least value, if any
    :param high: The greatest value, if any
    :param word: Which strings it takes (such as SAC's ``"auto"``), if any
    :param words: How to say them
    """

    kind: type
    low: float | None = None
    high: float | None = None
    word: Callable[[str], bool] | None = None
    words: str = ""

    def describe(self, high: float | None) -> str:
        """The allowed values, in words."""
        if self.kind is bool:
            return "true or false"
        text = "an integer" if self.kind is int else "a finite number"
        if self.low is not None and high is not None:
            text += f" in [{_number(self.low)}, {_number(high)}]"
        elif self.low is not None:
            text += f" >= {_number(self.low)}"
        return f"{self.words} or {text}" if self.words else text


_AUTO = "'auto'"
#: Constructor settings read from ``data`` when they are plain values, and what each may take.
SETTING_RULES: dict[str, _Rule] = {
    "learning_rate": _Rule(float, 0),
    "buffer_size": _Rule(int, 1),
    "learning_starts": _Rule(int, 0),
    "batch_size": _Rule(int, 1),
    "tau": _Rule(float, 0, 1),
    "gamma": _Rule(float, 0, 1),
    "gradient_steps": _Rule(int, -1),
    "policy_delay": _Rule(int, 1),
    "target_policy_noise": _Rule(float, 0),
    "target_noise_clip": _Rule(float, 0),
    "ent_coef": _Rule(float, 0, word=_auto_coefficient, words=f"{_AUTO}, 'auto_<positive number>'"),
    "target_update_interval": _Rule(int, 1),
    "target_entropy": _Rule(float, word=lambda text: text == "auto", words=_AUTO),
    "use_sde": _Rule(bool),
    "sde_sample_freq": _Rule(int, -1),
    "use_sde_at_warmup": _Rule(bool),
    "top_quantiles_to_drop_per_net": _Rule(int, 0),
}
#: Constructor settings read from ``data`` when they are plain numbers, strings or booleans.
PLAIN_SETTINGS: tuple[str, ...] = tuple(SETTING_RULES)
# Settings whose size the replay buffer's memory, or each sampled batch's, grows with.
_BUFFER_BOUNDED = ("buffer_size", "batch_size")


def shown(value: Any) -> str:
    """``repr(value)``, cut short: a hostile file's value may be a megabyte long."""
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:77]}..."


def check_plain(value: Any, field: str) -> None:
    """Refuse anything in ``value`` but plain JSON of finite numbers, nested at most :data:`_MAX_DEPTH` deep."""
    pending: list[tuple[str, Any, int]] = [(field, value, 0)]
    while pending:  # a loop, not recursion: a file may nest as deep as the JSON parser follows
        name, item, depth = pending.pop()
        if depth > _MAX_DEPTH:
            raise ValueError(f"the file's {field} nests deeper than {_MAX_DEPTH} levels")
        if isinstance(item, dict):
            if ":serialized:" in item:
                raise ValueError(f"refusing the file: {name} is not plain JSON (it is a pickle)")
            pending.extend((f"{name}[{key!r}]", entry, depth + 1) for key, entry in item.items())
        elif isinstance(item, list):
            pending.extend((f"{name}[{index}]", entry, depth + 1) for index, entry in enumerate(item))
        elif isinstance(item, float) and not math.isfinite(item):
            raise ValueError(f"the file's {name} is {item}; it must be a finite number")
        elif not (item is None or isinstance(item, bool | int | float | str)):
            raise ValueError(f"refusing the file: {name} is not plain JSON")


def _is_count(value: Any, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= high


def check_sizes(kwargs: dict[str, Any], max_parameters: int) -> None:
    """Refuse a ``net_arch`` or critic count that is not a small list of positive widths or a positive count."""
    arch = kwargs.get("net_arch")
    if arch is not None and not isinstance(arch, list | dict):
        raise ValueError(
            f"the file's policy_kwargs['net_arch'] is {shown(arch)}; it must be a list of layer widths "
            "or a dict of such lists, such as {'pi': [64, 64], 'qf': [64, 64]}"
        )
    lists = arch.items() if isinstance(arch, dict) else [(None, arch)] if arch is not None else []
    for key, widths in lists:
        field = "policy_kwargs['net_arch']" + (f"[{key!r}]" if key is not None else "")
        if (
            not isinstance(widths, list)
            or len(widths) > _MAX_LAYERS
            or not all(_is_count(width, max_parameters) for width in widths)
        ):
            raise ValueError(
                f"the file's {field} is {shown(widths)}; it must be a list of at most {_MAX_LAYERS} "
                f"integers in [1, {max_parameters:,}] (max_parameters)"
            )
    for key, high in (("n_critics", _MAX_CRITICS), ("n_quantiles", max_parameters)):
        if key in kwargs and not _is_count(kwargs[key], high):
            raise ValueError(
                f"the file's policy_kwargs[{key!r}] is {shown(kwargs[key])}; it must be an integer in [1, {high:,}]"
            )


def _checked_setting(key: str, value: Any, high: float | None) -> Any:
    """``value`` of the setting ``key``, if :data:`SETTING_RULES` allows it (``high`` overrides the rule's)."""
    rule = SETTING_RULES[key]
    high = rule.high if high is None else high
    if isinstance(value, str) and rule.word is not None and rule.word(value):
        return value
    if rule.kind is bool:
        fits = isinstance(value, bool)
    else:
        kinds = int if rule.kind is int else int | float
        fits = isinstance(value, kinds) and not isinstance(value, bool)
        fits = fits and (isinstance(value, int) or math.isfinite(value))
        fits = fits and (rule.low is None or value >= rule.low) and (high is None or value <= high)
    if not fits:
        raise ValueError(f"the file's {key} is {shown(value)}; it must be {rule.describe(high)}")
    return value


def file_settings(
    data: dict[str, Any], accepted: Mapping[str, Any], given: Mapping[str, Any], max_buffer_size: int
) -> dict[str, Any]:
    """The plain settings of :data:`PLAIN_SETTINGS` that ``data`` holds, checked, but those the caller gives."""
    settings: dict[str, Any] = {}
    for key in PLAIN_SETTINGS:
        if key not in accepted or key not in data or key in given:
            continue
        value = data[key]
        if isinstance(value, dict) and ":serialized:" in value:
            continue  # a pickle (a schedule, a numpy scalar): the caller passes it as a keyword argument
        try:
            settings[key] = _checked_setting(key, value, max_buffer_size if key in _BUFFER_BOUNDED else None)
        except ValueError as error:
            hint = f" (max_buffer_size; pass {key}=... or a larger max_buffer_size)" if key in _BUFFER_BOUNDED else ""
            raise ValueError(f"{error}{hint}") from None
    return settings


def counters(data: dict[str, Any]) -> dict[str, int]:
    """The file's ``num_timesteps`` and SB3's update count, where it holds them."""
    counters: dict[str, int] = {}
    for key in ("num_timesteps", "_n_updates"):
        value = data.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"the file's {key} is {shown(value)}; it must be an integer >= 0")
        counters[key] = value
    return counters


def check_space(data: dict[str, Any], key: str, space: gym.Space) -> None:
    entry = data.get(key)
    if entry is None:
        return
    if not isinstance(entry, dict):
        raise ValueError(f"the file's {key} is {shown(entry)}, not a space as SB3 writes it")
    shape = entry.get("_shape")
    if shape is None:
        return
    sizes = isinstance(shape, list) and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
    if not sizes or len(shape) > _MAX_DEPTH:
        raise ValueError(f"the file's {key}['_shape'] is {shown(shape)}; it must be a list of integers >= 0")
    if tuple(shape) != tuple(space.shape or ()):
        raise ValueError(f"the file's {key} has shape {tuple(shape)}, the env's has {space.shape}")
