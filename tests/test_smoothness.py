"""Smoothness metrics on signals with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_paramact.common.smoothness import caps_smoothness, mean_abs_delta

N_STEPS = 64


def sine(amplitude: float, cycles: int, n_steps: int = N_STEPS) -> np.ndarray:
    """``cycles`` whole periods over ``n_steps`` samples: all the energy on FFT bin ``cycles``."""
    return amplitude * np.sin(2 * np.pi * cycles * np.arange(n_steps) / n_steps)


@pytest.mark.parametrize("value", [0.0, 0.7, -1.0])
def test_constant_scores_zero(value: float) -> None:
    actions = np.full((N_STEPS, 3), value)
    assert caps_smoothness(actions) == pytest.approx(0.0, abs=1e-12)
    assert mean_abs_delta(actions) == 0.0


@pytest.mark.parametrize("amplitude, cycles", [(1.0, 4), (0.5, 4), (1.0, 9), (0.3, 20)])
@pytest.mark.parametrize("fs", [1.0, 50.0])
def test_sine_known_value(amplitude: float, cycles: int, fs: float) -> None:
    # Sm = 2 / (n fs) * A * f_m with n = N // 2 bins and f_m = m fs / N.
    n_bins = N_STEPS // 2
    expected = 2.0 / (n_bins * fs) * amplitude * (cycles * fs / N_STEPS)
    assert caps_smoothness(sine(amplitude, cycles), fs=fs) == pytest.approx(expected, rel=1e-9)


def test_higher_frequency_is_rougher() -> None:
    assert caps_smoothness(sine(1.0, 2)) < caps_smoothness(sine(1.0, 8)) < caps_smoothness(sine(1.0, 16))
    assert mean_abs_delta(sine(1.0, 2)) < mean_abs_delta(sine(1.0, 8))


def test_square_wave_rougher_than_its_sine() -> None:
    phase = 2 * np.pi * 4 * (np.arange(N_STEPS) + 0.5) / N_STEPS
    square = np.sign(np.sin(phase))
    # Compare with the sine of the square's own fundamental amplitude: the harmonics make the difference.
    fundamental = 2.0 / N_STEPS * np.abs(np.fft.fft(square)[4])
    assert caps_smoothness(square) > 2 * caps_smoothness(fundamental * np.sin(phase))


def test_dimensions_are_averaged() -> None:
    signal = sine(1.0, 4)
    both = np.stack([signal, np.zeros(N_STEPS)], axis=1)
    assert caps_smoothness(both) == pytest.approx(caps_smoothness(signal) / 2)
    assert mean_abs_delta(both) == pytest.approx(mean_abs_delta(signal) / 2)
    assert caps_smoothness(signal[:, None]) == pytest.approx(caps_smoothness(signal))


def test_mean_abs_delta_known_values() -> None:
    assert mean_abs_delta(np.array([1.0, -1.0, 1.0, -1.0, 1.0])) == pytest.approx(2.0)
    assert mean_abs_delta(np.linspace(0.0, 1.0, 11)) == pytest.approx(0.1)
    # sin at quarter periods: 0, 1, 0, -1, ... every step changes by exactly 1.
    assert mean_abs_delta(sine(1.0, N_STEPS // 4)) == pytest.approx(1.0)


@pytest.mark.parametrize("metric", [caps_smoothness, mean_abs_delta])
@pytest.mark.parametrize(
    "actions", [np.zeros(1), np.zeros((0, 2)), np.zeros((4, 2, 2)), np.array([0.0, np.nan, 1.0]), np.zeros((5, 0))]
)
def test_bad_actions_raise(metric, actions: np.ndarray) -> None:
    with pytest.raises(ValueError, match="actions"):
        metric(actions)


@pytest.mark.parametrize("fs", [0.0, -1.0, float("inf"), float("nan")])
def test_bad_fs_raises(fs: float) -> None:
    with pytest.raises(ValueError, match="fs"):
        caps_smoothness(np.zeros(8), fs=fs)
    with pytest.raises(TypeError, match="fs"):
        caps_smoothness(np.zeros(8), fs="1")  # type: ignore[arg-type]
