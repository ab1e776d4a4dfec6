"""The options of an action head, checked once: :class:`HeadOptions`.

Every path that builds a head (TD3, DDPG, SAC and TQC policies, the layers on their own, the registry and the
commands) makes one :class:`HeadOptions`, which validates when it is made; what is built from it is not
checked again. Torch and the standard library only.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Set
from dataclasses import dataclass
from typing import Any, Literal

import torch as th

Squash = Literal["tanh", "sigmoid"]
#: The squash names of the parameterised head (its ``squash`` option).
SQUASHES: tuple[str, ...] = ("tanh", "sigmoid")
#: Where the parameterised head's branches read: the pre-action ``x`` (the paper) or the last hidden layer.
BRANCH_FROM: tuple[str, ...] = ("pre_action", "features")
#: What the parameterised head learns (``learned``): both branches (the paper's head), the slope ``k`` alone
#: (``x0`` fixed at 0) or the shift ``x0`` alone (``k`` fixed at ``k_init``), to take the head apart.
LEARNED: tuple[str, ...] = ("both", "slope", "shift")
#: Head variant (``compare``, ``adapt``, the registry) -> the policy name registered by ``import sb3_paramact``.
HEAD_VARIANTS: dict[str, str] = {"param": "ParamTanhPolicy", "classic": "ClassicTanhPolicy"}
#: The slope bounds of the paper's head (``k`` in [0.1, 25]).
DEFAULT_K_RANGE: tuple[float, float] = (0.1, 25.0)

#: Largest allowed ``k_max``. At ``k = 1e4`` the float32 ``tanh(k * (x - x0))`` is already a hard step outside
#: ``|x - x0| < 1e-3`` (float32 ``tanh(z)`` rounds to exactly 1 for ``|z| > 9.02``), so larger slopes add nothing the
#: actor can express; they only scale the ``k`` branch's gradient (``dk/dz`` up to ``(k_max - k_min) / 4``)
#: toward float32 overflow (``3.4e38``), where ``k`` becomes ``inf`` and the action ``NaN``.
K_MAX_LIMIT = 1e4
#: Smallest allowed ``k_min``: the smallest normal float32, so that the head's ``k_min`` stays positive in float32.
K_MIN_LIMIT = float(th.finfo(th.float32).tiny)


def _number(value: object) -> float:
    """``value`` as a float if it is a real number (not a bool or a string), else ``TypeError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"not a real number: {value!r}")
    return float(value)


def check_k_range(k_range: tuple[float, float], k_init: float) -> tuple[float, float]:
    """Validate ``k_range`` and ``k_init`` and return ``k_range`` as a tuple of two floats.

    Allowed: ``K_MIN_LIMIT <= k_min < k_init < k_max <= K_MAX_LIMIT`` (``1.2e-38`` and ``1e4``), the slopes
    the float32 head computes without overflow (see :data:`K_MAX_LIMIT`).

    :param k_range: ``(k_min, k_max)``: two real numbers, e.g. a tuple or list (a string is not a pair)
    :param k_init: The slope at initialisation, a real number
    :raises TypeError: if ``k_range`` is not a pair of numbers or ``k_init`` not a number.
    :raises ValueError: unless all are finite and ``K_MIN_LIMIT <= k_min < k_init < k_max <= K_MAX_LIMIT``.
    """
    try:
        if isinstance(k_range, str | bytes | Mapping | Set):  # iterable, but not a pair of numbers
            raise TypeError
        k_min, k_max = (_number(v) for v in k_range)
    except (TypeError, ValueError) as error:
        raise TypeError(f"k_range must be a pair of numbers (k_min, k_max), got {k_range!r}") from error
    try:
        k_init = _number(k_init)
    except TypeError as error:
        raise TypeError(f"k_init must be a number, got {k_init!r}") from error
    if not all(math.isfinite(v) for v in (k_min, k_max, k_init)):
        raise ValueError(f"k_range and k_init must be finite, got k_range={k_range!r}, k_init={k_init!r}")
    if not 0.0 < k_min < k_init < k_max:
        raise ValueError(
            f"k_range and k_init must satisfy 0 < k_min < k_init < k_max, got k_range={k_range!r}, k_init={k_init!r}"
        )
    if k_max > K_MAX_LIMIT or k_min < K_MIN_LIMIT:
        raise ValueError(
            f"k_range must lie within [{K_MIN_LIMIT:.4g}, {K_MAX_LIMIT:g}] (the slopes the float32 head computes "
            f"without overflow: k_max <= {K_MAX_LIMIT:g}, k_min at least the smallest normal float32), "
            f"got k_range={k_range!r}"
        )
    return k_min, k_max


@dataclass(frozen=True)
class HeadOptions:
    """The options of one action head, validated when made (bad values raise naming the option and its choices).

    :param parameterised: The paper's ``tanh(k x - k x0)`` head (True) or the classic baseline (False)
    :param weight_norm: Weight-normalise the head's two layers
    :param k_range: ``(k_min, k_max)``, bounds of the slope ``k`` (parameterised head only)
    :param k_init: Slope at initialisation, where the head equals ``tanh(k_init * x)`` (parameterised only)
    :param branch_from: ``"pre_action"`` (the branches read ``x``) or ``"features"`` (the last hidden layer)
    :param squash: ``"tanh"`` or ``"sigmoid"`` (mapped to [-1, 1])
    :param learned: ``"both"`` (``k`` and ``x0``), ``"slope"`` (``x0 = 0``) or ``"shift"`` (``k = k_init``);
        the head keeps both branches' tensors, so files and exports keep their shapes (parameterised only)
    """

    parameterised: bool = True
    weight_norm: bool = False
    k_range: tuple[float, float] = DEFAULT_K_RANGE
    k_init: float = 1.0
    branch_from: str = "pre_action"
    squash: str = "tanh"
    learned: str = "both"

    def __post_init__(self) -> None:
        if not isinstance(self.weight_norm, bool):
            raise TypeError(f"weight_norm must be True or False, got {self.weight_norm!r}")
        if self.learned not in LEARNED:
            raise ValueError(f"learned must be one of {LEARNED}, got {self.learned!r}")
        if not self.parameterised:
            if self.learned != "both":
                raise ValueError(f"learned={self.learned!r} needs the parameterised head; the classic head learns both")
            return
        k_range = check_k_range(self.k_range, self.k_init)
        if self.branch_from not in BRANCH_FROM:
            raise ValueError(f"branch_from must be one of {BRANCH_FROM}, got {self.branch_from!r}")
        if self.squash not in SQUASHES:
            raise ValueError(f"squash must be one of {SQUASHES}, got {self.squash!r}")
        object.__setattr__(self, "k_range", k_range)
        object.__setattr__(self, "k_init", float(self.k_init))

    @classmethod
    def classic(cls, weight_norm: bool = False) -> HeadOptions:
        """The classic baseline head's options."""
        return cls(parameterised=False, weight_norm=weight_norm)

    @property
    def variant(self) -> str:
        """``"param"`` or ``"classic"`` (a key of :data:`HEAD_VARIANTS`)."""
        return "param" if self.parameterised else "classic"

    def policy_kwargs(self) -> dict[str, Any]:
        """The options as a head policy takes them in ``policy_kwargs`` (and saves them with the model)."""
        if not self.parameterised:
            return {"weight_norm": self.weight_norm}
        return {
            "k_range": self.k_range,
            "k_init": self.k_init,
            "branch_from": self.branch_from,
            "squash": self.squash,
            "weight_norm": self.weight_norm,
            # Only when set: the files and run ids of the full head stay as they were.
            **({"learned": self.learned} if self.learned != "both" else {}),
        }
