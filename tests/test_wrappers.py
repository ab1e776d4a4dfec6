"""Tests of the actuator response wrapper: each effect on known inputs, change over time, seeding, errors."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_paramact.common.wrappers import ActuatorResponseWrapper, lag_coefficient, parse_per_actuator


class RecordingEnv(gym.Env):
    """An env that only records the actions it receives; asymmetric bounds by default."""

    def __init__(self, low: Any = (0.0, -2.0), high: Any = (1.0, 5.0)) -> None:
        self.action_space = spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32))
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.received: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.received.append(np.array(action))
        return np.zeros(1, dtype=np.float32), 0.0, False, False, {}


def sent(env: ActuatorResponseWrapper, action: Any) -> np.ndarray:
    env.step(np.asarray(action, dtype=np.float32))
    inner = env.unwrapped
    assert isinstance(inner, RecordingEnv)
    return inner.received[-1]


def make(**kwargs: Any) -> ActuatorResponseWrapper:
    env = ActuatorResponseWrapper(RecordingEnv(), **kwargs)
    env.reset(seed=0)
    return env


# Bounds low=[0, -2], high=[1, 5]: reference (centre) [0.5, 1.5], span [0.5, 3.5].


def test_defaults_pass_actions_through() -> None:
    env = make()
    for action in ([0.0, -2.0], [1.0, 5.0], [0.3, 0.7], [0.9, -1.3]):
        np.testing.assert_allclose(sent(env, action), action, rtol=0, atol=1e-6)
    assert env.unwrapped.received[-1].dtype == np.float32


def test_gain_acts_about_the_reference() -> None:
    env = make(gain=[0.5, 2.0])
    # deviations from [0.5, 1.5]: [0.2, 1.0] -> [0.1, 2.0]
    np.testing.assert_allclose(sent(env, [0.7, 2.5]), [0.6, 3.5], atol=1e-6)


def test_bias_and_clip_to_bounds() -> None:
    env = make(bias=[0.1, -1.0])
    np.testing.assert_allclose(sent(env, [0.5, 1.5]), [0.6, 0.5], atol=1e-6)
    # 0.95 + 0.1 > 1 is clipped to the bound; -2 - 1 < -2 too
    np.testing.assert_allclose(sent(env, [0.95, -2.0]), [1.0, -2.0], atol=1e-6)


def test_deadzone_is_a_continuous_dead_band() -> None:
    env = make(deadzone=[0.1, 1.0])
    np.testing.assert_allclose(sent(env, [0.55, 2.0]), [0.5, 1.5], atol=1e-6)  # inside the band: rest
    np.testing.assert_allclose(sent(env, [0.8, 4.0]), [0.7, 3.0], atol=1e-6)  # outside: loses the band
    np.testing.assert_allclose(sent(env, [0.0, -2.0]), [0.1, -1.0], atol=1e-6)


def test_saturation_limits_the_deviation() -> None:
    env = make(saturation=[0.25, 1.0])
    np.testing.assert_allclose(sent(env, [1.0, -2.0]), [0.75, 0.5], atol=1e-6)
    np.testing.assert_allclose(sent(env, [0.6, 2.0]), [0.6, 2.0], atol=1e-6)


def test_order_deadzone_gain_bias_saturation() -> None:
    env = make(deadzone=[0.1, 0.5], gain=[2.0, 2.0], bias=[0.05, 0.5], saturation=[0.4, 2.0])
    # actuator 0: e=0.4 -> 0.3 -> 0.6 -> 0.65 -> 0.4 -> 0.9; actuator 1: e=1.5 -> 1.0 -> 2.0 -> 2.5 -> 2.0 -> 3.5
    np.testing.assert_allclose(sent(env, [0.9, 3.0]), [0.9, 3.5], atol=1e-6)
    # bias before saturation: a zero command still saturates at the offset only
    np.testing.assert_allclose(sent(env, [0.5, 1.5]), [0.55, 2.0], atol=1e-6)


def test_first_order_lag_step_response() -> None:
    tau = 4.0
    env = make(time_constant=[tau, 0.0])
    got = np.array([sent(env, [1.0, 5.0]) for _ in range(8)])
    steps = np.arange(1, 9)
    expected = 0.5 + 0.5 * (1.0 - np.exp(-steps / tau))  # 1 - exp(-m / tau) of the way after m steps
    np.testing.assert_allclose(got[:, 0], expected, atol=1e-6)
    np.testing.assert_allclose(got[:, 1], 5.0, atol=1e-6)  # tau = 0: no lag
    # the lag starts at rest again after a reset
    env.reset()
    np.testing.assert_allclose(sent(env, [1.0, 5.0])[0], expected[0], atol=1e-6)
    np.testing.assert_allclose(lag_coefficient(np.array([0.0, 1.0])), [1.0, 1.0 - np.exp(-1.0)])


@pytest.mark.parametrize("bad", [[float("nan"), 1.0], [0.2, float("nan")]])
def test_a_nan_action_is_refused_and_changes_nothing(bad: list[float]) -> None:
    env = make(time_constant=[4.0, 2.0])
    first = sent(env, [1.0, 5.0])
    with pytest.raises(ValueError, match="refuses an action with NaN"):
        env.step(np.asarray(bad, dtype=np.float32))
    inner = env.unwrapped
    assert isinstance(inner, RecordingEnv) and len(inner.received) == 1  # the env saw nothing
    assert env.total_steps == 1
    # the lag goes on from where it was, as if the NaN had never been sent
    twin = make(time_constant=[4.0, 2.0])
    sent(twin, [1.0, 5.0])
    after = sent(env, [1.0, 5.0])
    np.testing.assert_array_equal(after, sent(twin, [1.0, 5.0]))
    assert np.isfinite(after).all() and np.all(after != first)


def test_infinite_commands_are_clipped_to_the_bounds() -> None:
    env = make(time_constant=[2.0, 0.0])
    got = sent(env, [np.inf, -np.inf])
    np.testing.assert_allclose(got, [0.5 + 0.5 * (1.0 - np.exp(-0.5)), -2.0], atol=1e-6)


def test_explicit_reference() -> None:
    env = make(reference=[0.0, 0.0], gain=0.5, deadzone=[0.1, 0.0])
    np.testing.assert_allclose(sent(env, [0.5, 4.0]), [0.2, 2.0], atol=1e-6)
    np.testing.assert_allclose(env.span, [1.0, 5.0])


def test_drift_is_linear_in_total_steps_across_episodes() -> None:
    env = make(gain=1.0, drift={"gain": [-0.1, 0.0], "bias": [0.0, 0.25]})
    for step in range(3):
        np.testing.assert_allclose(env.parameters["gain"], [1.0 - 0.1 * step, 1.0])
        np.testing.assert_allclose(sent(env, [1.0, 1.5]), [0.5 + 0.5 * (1.0 - 0.1 * step), 1.5 + 0.25 * step])
    env.reset()  # wear is not undone by a new episode
    assert env.total_steps == 3
    np.testing.assert_allclose(sent(env, [1.0, 1.5]), [0.5 + 0.5 * 0.7, 2.25], atol=1e-6)


def test_drift_stays_in_the_valid_range() -> None:
    env = make(time_constant=1.0, drift={"time_constant": -0.5, "deadzone": 0.3})
    for _ in range(5):
        sent(env, [1.0, 5.0])
    values = env.parameters
    np.testing.assert_array_equal(values["time_constant"], [0.0, 0.0])
    np.testing.assert_allclose(values["deadzone"], [0.5, 1.5])  # actuator 0 stops at its span 0.5


def test_replacement_happens_at_the_given_step_and_restarts_wear() -> None:
    env = make(gain=1.0, change_at_step=3, change={"gain": [2.0, 0.5]}, drift={"gain": [-0.1, 0.0], "bias": 0.01})
    received = [sent(env, [0.6, 2.5]) for _ in range(6)]
    gains = [1.0, 0.9, 0.8, 2.0, 1.9, 1.8]  # actuator 0; step 3 is the first with the new part
    for step, (action, gain) in enumerate(zip(received, gains)):
        np.testing.assert_allclose(action[0], 0.5 + gain * 0.1 + 0.01 * step, atol=1e-6)
    np.testing.assert_allclose(received[2][1], 1.5 + 1.0 + 0.02, atol=1e-6)
    np.testing.assert_allclose(received[3][1], 1.5 + 0.5 + 0.03, atol=1e-6)  # bias keeps its drift


def test_randomisation_is_reproducible_with_a_seed_and_leaves_the_env_stream_alone() -> None:
    def gains(seed: int) -> list[np.ndarray]:
        env = ActuatorResponseWrapper(RecordingEnv(), randomize={"gain": (0.5, 1.5), "bias": ([0.0, -1.0], [0.0, 1.0])})
        env.reset(seed=seed)
        drawn = [env.parameters["gain"]]
        for _ in range(3):
            env.reset()
            drawn.append(env.parameters["gain"])
        assert np.all(env.parameters["bias"][0] == 0.0)
        return drawn

    first, again, other = gains(1), gains(1), gains(2)
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    assert all(np.all((g >= 0.5) & (g <= 1.5)) for g in first)
    assert len({tuple(g) for g in first}) == 4  # a new draw every episode

    plain = gym.make("Pendulum-v1")
    wrapped = ActuatorResponseWrapper(gym.make("Pendulum-v1"), randomize={"gain": (0.5, 1.5)})
    np.testing.assert_array_equal(plain.reset(seed=3)[0], wrapped.reset(seed=3)[0])
    np.testing.assert_array_equal(plain.reset()[0], wrapped.reset()[0])


def test_works_with_pendulum_and_the_same_seed_gives_the_same_episode() -> None:
    def rollout() -> np.ndarray:
        env = ActuatorResponseWrapper(gym.make("Pendulum-v1"), gain=0.5, time_constant=2.0, randomize={"bias": (-1, 1)})
        obs, _ = env.reset(seed=7)
        trajectory = [obs]
        for _ in range(20):
            obs, *_ = env.step(np.array([2.0], dtype=np.float32))
            trajectory.append(obs)
        return np.array(trajectory)

    np.testing.assert_array_equal(rollout(), rollout())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gain": [1.0, 1.0, 1.0]}, "gain must be one number or 2"),
        ({"bias": [[0.0, 0.0]]}, "bias must be one number or 2"),
        ({"gain": float("nan")}, "gain must be finite"),
        ({"time_constant": -1.0}, "time_constant .* must be >= 0"),
        ({"saturation": [0.6, 1.0]}, "saturation must lie within the action bounds"),
        ({"saturation": -0.1}, "saturation must lie within the action bounds"),
        ({"deadzone": [0.5, 0.0]}, "deadzone must be >= 0 and smaller than the range"),
        ({"deadzone": -0.1}, "deadzone must be >= 0"),
        ({"reference": [2.0, 0.0]}, "reference must lie within the action bounds"),
        ({"drift": {"stiffness": 0.1}}, "unknown parameter.*stiffness.*valid names"),
        ({"drift": {"gain": [0.1, 0.1, 0.1]}}, r"drift\['gain'\] must be one number or 2"),
        ({"change": {"gain": 0.5}}, "give both or neither"),
        ({"change_at_step": 5}, "give both or neither"),
        ({"change_at_step": -1, "change": {"gain": 0.5}}, "change_at_step must be a non-negative integer"),
        ({"change_at_step": 1.5, "change": {"gain": 0.5}}, "change_at_step must be a non-negative integer"),
        ({"change_at_step": 2, "change": {"time_constant": -2}}, r"change\['time_constant'\] .* must be >= 0"),
        ({"randomize": {"gain": (1.2, 0.8)}}, "needs low <= high"),
        ({"randomize": {"gain": 1.0}}, "must be a"),
        ({"randomize": {"deadzone": (0.0, 0.6)}}, "deadzone.* must be >= 0 and smaller"),
    ],
)
def test_invalid_settings_raise_a_clear_error(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ActuatorResponseWrapper(RecordingEnv(), **kwargs)


def test_non_box_and_unbounded_spaces_are_rejected() -> None:
    env = RecordingEnv()
    env.action_space = spaces.Discrete(3)  # type: ignore[assignment]
    with pytest.raises(TypeError, match="Box action space"):
        ActuatorResponseWrapper(env)
    with pytest.raises(ValueError, match="finite bounds"):
        ActuatorResponseWrapper(RecordingEnv(low=(-np.inf, 0.0), high=(1.0, 1.0)))
    with pytest.raises(ValueError, match="expected an action with 2 entries"):
        make().step(np.zeros(3, dtype=np.float32))


def test_parse_per_actuator() -> None:
    assert parse_per_actuator("0.5", "--gain") == 0.5
    assert parse_per_actuator("0.5,1,1", "--gain") == [0.5, 1.0, 1.0]
    with pytest.raises(ValueError, match="--gain must be a number"):
        parse_per_actuator("0.5,x", "--gain")
    with pytest.raises(ValueError, match="--gain must be finite"):
        parse_per_actuator("inf", "--gain")
