"""Each seed's own global random streams, put in place while that seed's work runs.

SB3 draws from numpy's and torch's global generators (replay sampling, exploration noise, target noise); a
model built with ``seed=s`` leaves them as ``set_random_seed(s)`` and its own initialisation left them.
:class:`SeedStreams` keeps both states per seed and puts seed ``i``'s in place for a block, so that each seed
draws the numbers it would draw alone. Python's ``random`` is not kept per seed: SB3's TD3/DDPG training draws
nothing from it.

numpy's ``get_state``/``set_state`` copy the 624-word Mersenne Twister key one word at a time (about 0.1 ms
each here, more than a small network's update per seed), so the numpy state is copied as memory instead: the
generator's C state through ``ctypes`` and the legacy Gaussian cache at offsets that :func:`_probe_gauss` finds
and checks once. Where the probe fails, the engine falls back to ``get_state``/``set_state``.
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

#: Bytes of numpy's ``mt19937_state``: 624 ``uint32`` words and an ``int`` position.
_MT_BYTES = 624 * 4 + 4


def _singleton() -> Any:
    return np.random.mtrand._rand  # type: ignore[attr-defined]


def _probe_gauss(rs: Any) -> tuple[int, int] | None:
    """The offsets, inside ``rs``, of its legacy Gaussian cache's flag (an ``int``) and value (a ``double``).

    Found by setting the state three ways through numpy's own ``set_state`` and seeing which bytes change, then
    checked by reading and writing them back through ``get_state``; ``None`` if anything does not match.
    """
    saved = rs.get_state()
    size = type(rs).__basicsize__

    def raw(has_gauss: int, gauss: float) -> bytes:
        rs.set_state((saved[0], saved[1], saved[2], has_gauss, gauss))
        return ctypes.string_at(id(rs), size)

    try:
        one_a, zero_a, one_b = raw(1, 1.25e-200), raw(0, 1.25e-200), raw(1, -3.5e150)
        flag = [i for i in range(size) if one_a[i] != zero_a[i]]
        value = [i for i in range(size) if one_a[i] != one_b[i]]
        if len(flag) != 1 or len(value) < 1 or max(value) - min(value) > 7:
            return None
        flag_at = flag[0] - (flag[0] % 4)  # the int's first byte (little or big end)
        value_at = min(value) - (min(value) % 8) if min(value) % 8 else min(value)
        if ctypes.c_int.from_address(id(rs) + flag_at).value != 1:
            return None
        if ctypes.c_double.from_address(id(rs) + value_at).value != -3.5e150:
            return None
        ctypes.c_int.from_address(id(rs) + flag_at).value = 0
        ctypes.c_double.from_address(id(rs) + value_at).value = 0.375
        state = rs.get_state()
        if state[3] != 0 or state[4] != 0.375:
            return None
        return flag_at, value_at
    except (ValueError, TypeError, OverflowError):
        return None
    finally:
        rs.set_state(saved)


_GAUSS_OFFSETS: dict[int, tuple[int, int] | None] = {}


@dataclass
class _State:
    numpy: Any
    torch: th.Tensor


class SeedStreams:
    """The global numpy and torch random states of N seeds; :meth:`active` runs a block with one seed's."""

    def __init__(self) -> None:
        self._states: list[_State] = []

    @staticmethod
    def _fast_offsets(rs: Any) -> tuple[int, int] | None:
        if type(rs._bit_generator).__name__ != "MT19937":
            return None
        key = id(type(rs))
        if key not in _GAUSS_OFFSETS:
            _GAUSS_OFFSETS[key] = _probe_gauss(rs)
        return _GAUSS_OFFSETS[key]

    @classmethod
    def _now(cls, reuse: _State | None = None) -> _State:
        """The global states now; the numpy key goes into ``reuse``'s buffer where it has one."""
        rs = _singleton()
        offsets = cls._fast_offsets(rs)
        if offsets is None:
            numpy_state: Any = rs.get_state()
        else:
            old = reuse.numpy if reuse is not None else None
            fits = isinstance(old, tuple) and len(old) == 3 and isinstance(old[0], ctypes.Array)
            mt = old[0] if fits else ctypes.create_string_buffer(_MT_BYTES)  # type: ignore[index]
            ctypes.memmove(mt, rs._bit_generator.ctypes.state_address, _MT_BYTES)
            flag = ctypes.c_int.from_address(id(rs) + offsets[0]).value
            value = ctypes.c_double.from_address(id(rs) + offsets[1]).value
            numpy_state = (mt, flag, value)
        return _State(numpy_state, th.get_rng_state())

    @classmethod
    def _restore(cls, state: _State) -> None:
        rs = _singleton()
        offsets = cls._fast_offsets(rs)
        if isinstance(state.numpy, tuple) and len(state.numpy) == 3 and offsets is not None:
            mt, flag, value = state.numpy
            ctypes.memmove(rs._bit_generator.ctypes.state_address, mt, _MT_BYTES)
            ctypes.c_int.from_address(id(rs) + offsets[0]).value = flag
            ctypes.c_double.from_address(id(rs) + offsets[1]).value = value
        else:
            rs.set_state(state.numpy)
        th.set_rng_state(state.torch)

    def capture(self) -> int:
        """Keep the global states as they are now as the next seed's; return that seed's index."""
        self._states.append(self._now())
        return len(self._states) - 1

    def __len__(self) -> int:
        return len(self._states)

    @contextlib.contextmanager
    def active(self, i: int) -> Iterator[None]:
        """Run the block with seed ``i``'s states in place and keep what it drew as seed ``i``'s.

        The states in place before are not put back (that is :meth:`kept`'s job, once around many blocks).
        """
        self._restore(self._states[i])
        try:
            yield
        finally:
            self._states[i] = self._now(reuse=self._states[i])

    @staticmethod
    @contextlib.contextmanager
    def kept() -> Iterator[None]:
        """Put the global states back as they were before the block, whatever seeds ran inside it."""
        before = SeedStreams._now()
        try:
            yield
        finally:
            SeedStreams._restore(before)
