"""Action smoothness metrics of one episode: the CAPS frequency measure and the mean step-to-step change.

NumPy only: nothing here knows about torch, SB3 or gymnasium.
"""

from __future__ import annotations

import math

import numpy as np

#: The fewest steps an episode needs for both measures: they compare consecutive actions.
MIN_STEPS = 2


def _as_episode(actions: np.ndarray, min_steps: int) -> np.ndarray:
    """Return ``actions`` as a float ``(T, n_dims)`` array, checking its shape and values."""
    array = np.asarray(actions, dtype=np.float64)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise ValueError(f"actions must have shape (T,) or (T, n_dims), got shape {np.shape(actions)}")
    if array.shape[0] < min_steps or array.shape[1] < 1:
        raise ValueError(f"actions must hold at least {min_steps} steps of at least one dimension, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("actions must be finite (no NaN or inf)")
    return array


def caps_smoothness(actions: np.ndarray, fs: float = 1.0) -> float:
    r"""Smoothness ``Sm`` of an action sequence (Mysore et al., CAPS, 2021); lower is smoother.

    For each action dimension, with ``N`` steps and ``n = N // 2`` frequency bins,

    .. math::
        Sm = \frac{2}{n f_s} \sum_{i=0}^{n-1} M_i f_i, \qquad
        M_i = \frac{2}{N} |X_i|, \qquad f_i = \frac{i f_s}{N},

    where ``X = FFT(a)``; the result is the mean over dimensions. As in the CAPS reference code, the
    bins are the first ``N // 2`` of the FFT (the Nyquist bin is left out); the frequencies are the
    exact bin frequencies. A constant scores 0 (all amplitude at ``f = 0``); a sine of amplitude ``A``
    on bin ``m`` scores ``2 A f_m / (n f_s)``. Since ``f_i / f_s = i / N``, the value does not depend on
    ``fs``; the argument keeps the formula's form.

    :param actions: Actions of one episode, shape ``(T,)`` or ``(T, n_dims)``, ``T >= 2``
    :param fs: Sampling frequency in Hz (control steps per second); ``1.0`` gives frequencies in cycles per step
    :return: ``Sm`` averaged over the action dimensions
    :raises ValueError: for a bad shape, fewer than two steps, non-finite actions, or ``fs <= 0``
    :raises TypeError: if ``fs`` is not a number
    """
    if isinstance(fs, bool) or not isinstance(fs, (int, float, np.integer, np.floating)):
        raise TypeError(f"fs must be a positive number, got {fs!r}")
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive finite number, got {fs!r}")
    array = _as_episode(actions, min_steps=MIN_STEPS)
    n_steps = array.shape[0]
    n_bins = n_steps // 2
    amplitudes = 2.0 / n_steps * np.abs(np.fft.fft(array, axis=0)[:n_bins])
    freqs = np.arange(n_bins) * fs / n_steps
    per_dim = 2.0 / (n_bins * fs) * np.sum(amplitudes * freqs[:, None], axis=0)
    return float(np.mean(per_dim))


def mean_abs_delta(actions: np.ndarray) -> float:
    """Mean over steps and dimensions of ``|a_{t+1} - a_t|``; 0 for a constant action.

    :param actions: Actions of one episode, shape ``(T,)`` or ``(T, n_dims)``, ``T >= 2``
    :return: The mean absolute step-to-step change
    :raises ValueError: for a bad shape, fewer than two steps, or non-finite actions
    """
    array = _as_episode(actions, min_steps=MIN_STEPS)
    return float(np.mean(np.abs(np.diff(array, axis=0))))
