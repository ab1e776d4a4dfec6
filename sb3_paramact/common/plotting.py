"""Figure helpers without pyplot: the paper's Figure 2 (learned activation curves), robust axis limits and
deterministic PNG bytes."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import torch as th
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from sb3_paramact.heads.layers import SquashFn

N_CURVE_POINTS = 101
#: The colour map of an activation curve's position in its episode (bright: start, dark: end).
PROGRESS_CMAP = "viridis_r"


def png_bytes(figure: Figure, dpi: int = 100) -> bytes:
    """``figure`` as PNG, the same bytes on every call for the same figure (no software or date metadata).

    :param figure: A figure built without pyplot
    :param dpi: Resolution
    """
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    return buffer.getvalue()


def robust_limits(values: Sequence[float] | np.ndarray, whisker: float = 1.5, pad: float = 0.06) -> tuple[float, float]:
    """Axis limits that hold the bulk of ``values`` and leave out outliers beyond Tukey's fences.

    The limits span the smallest and largest values inside ``[Q1 - whisker IQR, Q3 + whisker IQR]``, padded
    by ``pad`` of that span on each side, so that one extreme point (an untrained checkpoint) does not
    squash the rest.

    :param values: The plotted values (non-finite ones are ignored)
    :param whisker: Fence distance in interquartile ranges
    :param pad: Margin on each side, as a fraction of the span
    :return: ``(low, high)``; ``(-1, 1)`` when there is no finite value
    """
    data = np.asarray(values, np.float64)
    data = data[np.isfinite(data)]
    if data.size == 0:
        return -1.0, 1.0
    q1, q3 = np.quantile(data, [0.25, 0.75])
    inside = data[(data >= q1 - whisker * (q3 - q1)) & (data <= q3 + whisker * (q3 - q1))]
    low, high = float(inside.min()), float(inside.max())
    span = high - low or max(abs(high), 1.0)
    return low - pad * span, high + pad * span


def progress_colorbar(fig: Figure, axes: Sequence[Axes]) -> None:
    """A colour bar for the curves' position in the episode, beside ``axes``."""
    mappable = ScalarMappable(norm=Normalize(0.0, 1.0), cmap=colormaps[PROGRESS_CMAP])
    bar = fig.colorbar(mappable, ax=list(axes), shrink=0.9, pad=0.02)
    bar.set_label("position in the episode (0: start, 1: end)", fontsize=7)
    bar.ax.tick_params(labelsize=6)


def draw_activation_curves(
    fig: Figure,
    names: Sequence[str],
    k: np.ndarray | th.Tensor,
    x0: np.ndarray | th.Tensor,
    progress: np.ndarray,
    squash: SquashFn,
    k_range: tuple[float, float],
    max_columns: int = 4,
    axes: Sequence[Axes] | None = None,
    colorbar: bool = True,
) -> list[Axes]:
    """Draw one panel per actuator: the curves ``squash(x, k_t, x0_t)`` at the given states.

    Each state's curve is coloured by its ``progress`` through the episode, bright (0, start) to dark
    (1, end); dashed black is plain ``tanh(x)``, dotted grey the curves of ``k_min`` and ``k_max``.

    :param fig: The figure to draw into
    :param names: One name per actuator
    :param k: Slopes, ``(states, actuators)``
    :param x0: Shifts, ``(states, actuators)``
    :param progress: Position of each state in the episode, ``(states,)`` in [0, 1]
    :param squash: ``param_tanh`` or ``param_sigmoid``
    :param k_range: ``(k_min, k_max)``
    :param max_columns: Panels per row (when ``axes`` is not given)
    :param axes: One panel per actuator to draw into; by default new panels in a grid over ``fig``
    :param colorbar: Add the colour bar of ``progress`` beside the panels
    :return: The panels, one per actuator
    """
    k, x0 = th.as_tensor(k, dtype=th.float32), th.as_tensor(x0, dtype=th.float32)
    if axes is None:
        n_cols = min(len(names), max_columns)
        n_rows = -(-len(names) // n_cols)
        axes = [fig.add_subplot(n_rows, n_cols, i + 1) for i in range(len(names))]
    if len(axes) != len(names):
        raise ValueError(f"axes: need one per actuator ({len(names)}), got {len(axes)}")
    colours = colormaps[PROGRESS_CMAP](progress)
    for i, (name, ax) in enumerate(zip(names, axes)):
        limit = max(3.0, float(x0[:, i].abs().max()) + 1.0)
        x = th.linspace(-limit, limit, N_CURVE_POINTS)
        curves = squash(x[None, :], k[:, i : i + 1], x0[:, i : i + 1]).numpy()
        segments = np.stack([np.broadcast_to(x.numpy(), curves.shape), curves], axis=-1)
        ax.add_collection(LineCollection(list(segments), colors=colours, linewidths=1.0))
        for slope in k_range:
            ax.plot(x.numpy(), squash(x, th.tensor(slope), th.tensor(0.0)).numpy(), ":", color="grey", lw=0.8)
        ax.plot(x.numpy(), th.tanh(x).numpy(), "--", color="black", lw=0.8)
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-1.05, 1.05)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("pre-activation x", fontsize=7)
        ax.set_ylabel("squashed output", fontsize=7)
        ax.tick_params(labelsize=7)
    if colorbar:
        progress_colorbar(fig, axes)
    return list(axes)
