"""Wrappers of a training environment: a model of imperfect actuators (:class:`ActuatorResponseWrapper`), and a
check that stops a run at its first non-finite value (:class:`FiniteCheck`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecCheckNan, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

#: Names of the response parameters, in the order the effects are applied (the lag acts last).
RESPONSE_PARAMETERS: tuple[str, ...] = ("deadzone", "gain", "bias", "saturation", "time_constant")

# Mixed into the seed of the wrapper's own generator, so its draws are not the env's draws.
_RNG_STREAM = 0x5EED_AC7


def lag_coefficient(time_constant: np.ndarray) -> np.ndarray:
    """Per-step smoothing factor ``alpha = 1 - exp(-1 / tau)`` of a first-order lag (``alpha = 1`` for ``tau = 0``).

    :param time_constant: ``tau`` in steps, ``>= 0``
    :return: ``alpha`` in ``(0, 1]``, same shape
    """
    tau = np.asarray(time_constant, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.where(tau > 0.0, -np.expm1(-1.0 / np.where(tau > 0.0, tau, 1.0)), 1.0)


def actuator_response(
    command: np.ndarray,
    lag_state: np.ndarray,
    *,
    gain: np.ndarray,
    bias: np.ndarray,
    deadzone: np.ndarray,
    saturation: np.ndarray,
    time_constant: np.ndarray,
    reference: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the actuator model of :class:`ActuatorResponseWrapper` (all arrays of shape ``(n,)``).

    :param command: The agent's action ``u`` in env units
    :param lag_state: The lag's state ``z_{t-1}`` (deviation from the reference; 0 at rest)
    :param gain: Gain ``g``
    :param bias: Offset ``b`` in env units
    :param deadzone: Half-width ``d`` of the dead band around the reference, in env units
    :param saturation: Largest deviation ``s`` from the reference the actuator can produce, in env units
    :param time_constant: Lag time constant ``tau`` in steps
    :param reference: The actuator's rest point ``r``
    :param low: Lower action bounds
    :param high: Upper action bounds
    :return: ``(action, new_lag_state)``: the action the env receives and ``z_t``
    """
    e = np.clip(command, low, high) - reference
    e = np.sign(e) * np.maximum(np.abs(e) - deadzone, 0.0)
    e = gain * e + bias
    e = np.clip(e, -saturation, saturation)
    z = lag_state + lag_coefficient(time_constant) * (e - lag_state)
    return np.clip(reference + z, low, high), z


class ActuatorResponseWrapper(gym.ActionWrapper):
    r"""Passes the agent's actions through a model of imperfect actuators before the environment sees them.

    Everything is in the env's action units and per actuator (one entry of the flattened action). With
    ``u`` the agent's action clipped to the bounds, ``r`` the reference (rest point; the centre of the
    bounds by default) and ``e = u - r``, each step computes, in this order:

    1. dead band: ``e <- sign(e) * max(|e| - deadzone, 0)`` (continuous: commands within ``deadzone`` of
       ``r`` do nothing, larger ones lose ``deadzone``);
    2. gain: ``e <- gain * e``;
    3. bias: ``e <- e + bias``;
    4. saturation: ``e <- clip(e, -saturation, saturation)``;
    5. first-order lag with time constant ``tau`` in steps: ``z_t = z_{t-1} + alpha (e - z_{t-1})`` with
       ``alpha = 1 - exp(-1 / tau)`` (``alpha = 1``, no lag, for ``tau = 0``); after ``m`` steps of a
       constant command the lag has covered ``1 - exp(-m / tau)`` of the way; ``z`` is 0 (at rest) after
       every ``reset``;
    6. the env receives ``clip(r + z_t, low, high)``.

    The defaults (``gain=1, bias=0, deadzone=0, saturation=None, time_constant=0``) pass actions through.

    An action with a NaN entry is refused with a ``ValueError`` before anything changes (the lag state, the
    step count and the env are as they were): a NaN would otherwise stay in the lag state until the next
    ``reset``. Infinite entries are commands beyond a bound and are clipped to it, like any other.

    Change over time counts ``t``, the env steps taken since the wrapper was built, across episodes
    (:attr:`total_steps`; the action of step ``t`` uses the values at ``t``, the first step is ``t = 0``):

    - wear: ``drift={"gain": -1e-4}`` adds ``t * drift`` to a parameter;
    - replacement: ``change_at_step=N, change={"gain": [0.5, 1]}`` sets the named parameters to new values
      from step ``N`` on; their drift then restarts from the new values (``value + (t - N) * drift``);
    - domain randomisation: ``randomize={"gain": (0.8, 1.2)}`` draws each actuator's value uniformly from
      the range at every ``reset``, replacing the constructor's value (drift still applies). The draws
      come from the wrapper's own generator, seeded by ``reset(seed=...)``, so runs are reproducible and
      the env's own random stream (e.g. its initial states) is the same as without the wrapper.

    Drift never takes a parameter out of its valid range: ``deadzone`` and ``saturation`` stay within
    ``[0, span]`` and ``time_constant`` at or above 0, where ``span = max(high - r, r - low)``.

    :param env: Environment with a ``Box`` action space with finite bounds
    :param gain: Gain about the reference (any finite number; negative reverses the actuator)
    :param bias: Offset in env units
    :param deadzone: Half-width of the dead band in env units, ``0 <= deadzone < span``
    :param saturation: Largest deviation from the reference in env units, ``0 <= saturation <= span``;
        ``None`` means no saturation (``span``)
    :param time_constant: Lag time constant in steps, ``>= 0``; 0 passes actions through
    :param reference: The actuators' rest point, inside the bounds; ``None`` means the centre of the bounds
    :param drift: Per-step change of any of the five parameters
    :param change_at_step: Step ``N`` at which ``change`` takes effect (with ``change``)
    :param change: New values of some parameters from step ``N`` on (with ``change_at_step``)
    :param randomize: ``(low, high)`` range per parameter, drawn at each reset

    Each parameter (and each ``drift``, ``change`` and ``randomize`` bound) is one number for all
    actuators or a sequence with one per actuator.

    :raises TypeError: if the action space is not a ``Box``
    :raises ValueError: for infinite bounds, a wrong length, an unknown parameter name or a value out of
        its range
    """

    def __init__(
        self,
        env: gym.Env,
        gain: float | Sequence[float] = 1.0,
        bias: float | Sequence[float] = 0.0,
        deadzone: float | Sequence[float] = 0.0,
        saturation: float | Sequence[float] | None = None,
        time_constant: float | Sequence[float] = 0.0,
        *,
        reference: float | Sequence[float] | None = None,
        drift: Mapping[str, float | Sequence[float]] | None = None,
        change_at_step: int | None = None,
        change: Mapping[str, float | Sequence[float]] | None = None,
        randomize: Mapping[str, tuple[float | Sequence[float], float | Sequence[float]]] | None = None,
    ) -> None:
        super().__init__(env)
        self._read_bounds(env.action_space)
        self._set_reference(reference)
        base = {
            "gain": gain,
            "bias": bias,
            "deadzone": deadzone,
            "saturation": self.span if saturation is None else saturation,
            "time_constant": time_constant,
        }
        self._base = {name: self._checked(name, value) for name, value in base.items()}
        self._drift = {name: np.zeros(self.num_actuators) for name in RESPONSE_PARAMETERS}
        for name, value in self._mapping("drift", drift).items():
            self._drift[name] = self._per_actuator(f"drift[{name!r}]", value)
        self._set_change(change_at_step, change)
        self._set_randomize(randomize)
        self._episode_base = {name: value.copy() for name, value in self._base.items()}
        self._rng = np.random.default_rng()
        self._lag_state = np.zeros(self.num_actuators)
        self.total_steps = 0

    def _read_bounds(self, space: spaces.Space) -> None:
        if not isinstance(space, spaces.Box):
            raise TypeError(f"ActuatorResponseWrapper needs a gymnasium.spaces.Box action space, got {space!r}")
        self.low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise ValueError(f"the action space must have finite bounds, got low={space.low}, high={space.high}")
        self.num_actuators = self.low.size
        self._shape = space.shape
        self._dtype = space.dtype

    def _set_reference(self, reference: float | Sequence[float] | None) -> None:
        if reference is None:
            self.reference = (self.low + self.high) / 2.0
        else:
            self.reference = self._per_actuator("reference", reference)
            if np.any(self.reference < self.low) or np.any(self.reference > self.high):
                raise ValueError(
                    f"reference must lie within the action bounds low={self.low.tolist()}, "
                    f"high={self.high.tolist()}, got {self.reference.tolist()}"
                )
        self.span = np.maximum(self.high - self.reference, self.reference - self.low)

    def _set_change(self, change_at_step: int | None, change: Mapping[str, Any] | None) -> None:
        if (change is None) != (change_at_step is None):
            raise ValueError("change and change_at_step go together: give both or neither")
        if change_at_step is not None and (
            isinstance(change_at_step, bool) or not isinstance(change_at_step, int | np.integer) or change_at_step < 0
        ):
            raise ValueError(f"change_at_step must be a non-negative integer (a step count), got {change_at_step!r}")
        self.change_at_step = None if change_at_step is None else int(change_at_step)
        self._change = {
            name: self._checked(name, value, label=f"change[{name!r}]")
            for name, value in self._mapping("change", change).items()
        }

    def _set_randomize(self, randomize: Mapping[str, Any] | None) -> None:
        self._randomize: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, bounds in self._mapping("randomize", randomize).items():
            if not isinstance(bounds, Sequence) or isinstance(bounds, str) or len(bounds) != 2:
                raise ValueError(f"randomize[{name!r}] must be a (low, high) pair, got {bounds!r}")
            lo = self._checked(name, bounds[0], label=f"randomize[{name!r}] low")
            hi = self._checked(name, bounds[1], label=f"randomize[{name!r}] high")
            if np.any(lo > hi):
                raise ValueError(f"randomize[{name!r}] needs low <= high, got low={lo.tolist()}, high={hi.tolist()}")
            self._randomize[name] = (lo, hi)

    def _per_actuator(self, label: str, value: Any) -> np.ndarray:
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{label} must be a number or one number per actuator, got {value!r}") from error
        if array.ndim == 0:
            array = np.full(self.num_actuators, float(array))
        elif array.ndim != 1 or array.size != self.num_actuators:
            raise ValueError(f"{label} must be one number or {self.num_actuators} (one per actuator), got {value!r}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{label} must be finite, got {value!r}")
        return array

    def _checked(self, name: str, value: Any, label: str | None = None) -> np.ndarray:
        """``value`` as a per-actuator array, after checking it is a valid ``name``."""
        label = name if label is None else label
        array = self._per_actuator(label, value)
        span = self.span.tolist()
        if name == "time_constant" and np.any(array < 0.0):
            raise ValueError(f"{label} (in steps) must be >= 0, got {array.tolist()}")
        if name == "deadzone" and (np.any(array < 0.0) or np.any(array >= self.span)):
            raise ValueError(
                f"{label} must be >= 0 and smaller than the range on either side of the reference "
                f"(span={span}), got {array.tolist()}"
            )
        if name == "saturation" and (np.any(array < 0.0) or np.any(array > self.span)):
            raise ValueError(
                f"{label} must lie within the action bounds: 0 <= saturation <= span={span} "
                f"(largest distance from the reference to a bound), got {array.tolist()}"
            )
        return array

    @staticmethod
    def _mapping(label: str, value: Mapping[str, Any] | None) -> dict[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            raise TypeError(f"{label} must be a dict of parameter name -> value, got {value!r}")
        unknown = sorted(set(value) - set(RESPONSE_PARAMETERS))
        if unknown:
            raise ValueError(f"{label} has unknown parameter(s) {unknown}; valid names: {list(RESPONSE_PARAMETERS)}")
        return dict(value)

    def parameters_at(self, step: int) -> dict[str, np.ndarray]:
        """The response parameters at env step ``step`` of the current episode's settings.

        :param step: Total env step count (as :attr:`total_steps`)
        :return: One ``(n,)`` array per parameter name
        """
        values = {}
        for name in RESPONSE_PARAMETERS:
            if self.change_at_step is not None and name in self._change and step >= self.change_at_step:
                value = self._change[name] + self._drift[name] * (step - self.change_at_step)
            else:
                value = self._episode_base[name] + self._drift[name] * step
            values[name] = value
        values["deadzone"] = np.clip(values["deadzone"], 0.0, self.span)
        values["saturation"] = np.clip(values["saturation"], 0.0, self.span)
        values["time_constant"] = np.maximum(values["time_constant"], 0.0)
        return values

    @property
    def parameters(self) -> dict[str, np.ndarray]:
        """The response parameters the next step will use (for logging), one ``(n,)`` array per name."""
        return self.parameters_at(self.total_steps)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the lag, and draw this episode's randomised parameters.

        :param seed: Seeds the env and the wrapper's own generator
        :param options: Passed to the env
        """
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), _RNG_STREAM])
        for name, (lo, hi) in self._randomize.items():
            self._episode_base[name] = self._rng.uniform(lo, hi)
        self._lag_state = np.zeros(self.num_actuators)
        return self.env.reset(seed=seed, options=options)

    def action(self, action: Any) -> np.ndarray:
        """The action the env receives for the agent's ``action``; advances the lag and the step count.

        :raises ValueError: for a wrong number of entries or a NaN entry (then nothing changes)
        """
        command = np.asarray(action, dtype=np.float64).reshape(-1)
        if command.size != self.num_actuators:
            raise ValueError(f"expected an action with {self.num_actuators} entries, got shape {np.shape(action)}")
        if np.isnan(command).any():
            raise ValueError(
                f"ActuatorResponseWrapper refuses an action with NaN entries, got {command.tolist()}; the lag state "
                "and the step count are unchanged"
            )
        values = self.parameters_at(self.total_steps)
        response, self._lag_state = actuator_response(
            command, self._lag_state, reference=self.reference, low=self.low, high=self.high, **values
        )
        self.total_steps += 1
        return response.reshape(self._shape).astype(self._dtype)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        return self.env.step(self.action(action))


class TerminalCut(gym.Wrapper):
    """End every episode after ``steps`` steps as a terminal state (``terminated``), not a truncation.

    What a training loop that sets ``done=True`` at a time limit does: SB3's replay buffer then does not
    bootstrap through the cut. The wrapped env must not end its episodes later (make it with
    ``max_episode_steps=steps`` to lift its own limit).

    :param env: The env
    :param steps: Steps per episode, at least 1
    """

    def __init__(self, env: gym.Env, steps: int) -> None:
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
        super().__init__(env)
        self.steps = steps
        self._taken = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._taken = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._taken += 1
        if self._taken >= self.steps:
            terminated, truncated = True, False
        return observation, reward, terminated, truncated, info


class NonFiniteError(ValueError):
    """A NaN or an infinity reached a training environment (:class:`FiniteCheck`)."""


class FiniteCheck(VecCheckNan):
    """SB3's :class:`~stable_baselines3.common.vec_env.VecCheckNan` that raises one line naming the step.

    Checks the actions a model sends and the observations and rewards the environment returns; the first NaN or
    infinity raises :class:`NonFiniteError`: ``training step 1234: found nan in actions (from the model)``.

    :param venv: The vectorised training environment
    :param name: What the environment trains, for the message (e.g. a run id)
    """

    def __init__(self, venv: VecEnv, name: str = "") -> None:
        super().__init__(venv, raise_exception=True)
        self.name = name
        self.steps = 0

    def _refuse(self, where: str, **values: Any) -> None:
        found = [f"{kind} in {part}" for key, value in values.items() for part, kind in self._found(key, value)]
        if found:
            prefix = f"{self.name}: " if self.name else ""
            raise NonFiniteError(f"{prefix}training step {self.steps}: found {', '.join(found)} ({where})")

    def _found(self, name: str, value: Any) -> list[tuple[str, str]]:
        if isinstance(value, dict):
            return [pair for key, item in value.items() for pair in self._found(f"{name}.{key}", item)]
        if isinstance(value, tuple):
            return [pair for i, item in enumerate(value) for pair in self._found(f"{name}.{i}", item)]
        array = np.asarray(value)
        # One pass over the values when all is well: SB3's own check makes four.
        return [] if np.isfinite(array).all() else self.check_array_value(name, array)

    def step_async(self, actions: np.ndarray) -> None:
        self.steps += 1
        self._refuse("from the model", actions=actions)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        self._refuse("from the environment", observations=observations, rewards=rewards)
        return observations, rewards, dones, infos

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        self._refuse("from the environment's reset", observations=observations)
        return observations


def parse_per_actuator(text: str, name: str) -> float | list[float]:
    """Parse a command-line value: ``"0.5"`` -> ``0.5``, ``"0.5,1,1"`` -> ``[0.5, 1.0, 1.0]``.

    :param text: One number or a comma-separated list
    :param name: Option name for the error message
    :raises ValueError: if an entry is not a finite number
    """
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError as error:
        raise ValueError(f"{name} must be a number or a comma-separated list of numbers, got {text!r}") from error
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be finite, got {text!r}")
    return values[0] if len(values) == 1 else values
