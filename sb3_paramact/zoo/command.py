"""rl-zoo3's ``train`` and ``enjoy`` with the CAPS algorithms (``caps_td3``, ``caps_ddpg``, ``caps_sac``,
``caps_tqc``) in its algorithm table.

rl-zoo3 builds its ``--algo`` choices from ``rl_zoo3.utils.ALGOS`` before it imports ``--gym-packages``, so a
package cannot add an algorithm on import; this command adds them first, then runs rl-zoo3's own command
with the same arguments::

    sb3-paramact zoo train --algo caps_td3 --env Pendulum-v1 --conf-file "$(sb3-paramact hyperparams caps_td3)"
    sb3-paramact zoo enjoy --algo caps_td3 --env Pendulum-v1 -f logs/

(also ``python -m sb3_paramact.zoo.command train ...``). Everything else is rl-zoo3's: options, log folders
(``logs/caps_td3/...``), ``-params`` overrides, ``--optimize`` (each CAPS algorithm searches its base algorithm's
space, with the head's: :mod:`sb3_paramact.zoo.tuning`), ``--track`` and its ``--wandb-*`` options (Weights &
Biases: ``pip install wandb``; without it, one line naming that command). The policy names are registered by
importing this package, so ``--gym-packages sb3_paramact`` is not needed here. Needs the ``zoo`` extra. The
packaged YAML files cover ``caps_td3`` and ``caps_ddpg``; ``caps_sac`` and ``caps_tqc`` take a ``--conf-file`` of
your own (rl-zoo3's SAC/TQC entries plus the ``caps_*`` keys).
"""

from __future__ import annotations

import sys

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_paramact.algorithms import ALGORITHMS
from sb3_paramact.common.extras import MissingExtraError, import_extra, report_missing_extra
from sb3_paramact.zoo.tuning import install_samplers

ZOO_COMMANDS: tuple[str, ...] = ("train", "enjoy")

ZOO_ALGO_NAMES: tuple[str, ...] = tuple(sorted(name for name, algorithm in ALGORITHMS.items() if algorithm.caps))
"""The names :func:`zoo_caps_algos` returns, known without importing sb3-contrib."""

_PROG = "sb3-paramact zoo"
_PURPOSE = "this command"


def zoo_caps_algos() -> dict[str, type[BaseAlgorithm]]:
    """The CAPS algorithms that ``sb3-paramact zoo`` adds to rl-zoo3, by ``--algo`` name.

    :raises MissingExtraError: if sb3-contrib (for ``caps_tqc``; rl-zoo3 installs it) is not installed
    """
    import_extra("sb3_contrib", "zoo", _PURPOSE)  # caps_tqc's, with the zoo extra's pip line if it is missing
    return {name: ALGORITHMS[name].load() for name in ZOO_ALGO_NAMES}


def register_zoo_algos() -> None:
    """Add :func:`zoo_caps_algos` to rl-zoo3's ``ALGOS``; calling it again changes nothing.

    :raises MissingExtraError: if rl-zoo3 is not installed (``pip install "sb3-paramact[zoo]"``)
    """
    utils = import_extra("rl_zoo3.utils", "zoo", _PURPOSE)
    utils.ALGOS.update(zoo_caps_algos())


def main(argv: list[str] | None = None) -> int:
    """Run ``sb3-paramact zoo train|enjoy ...``; returns the process exit code.

    :param argv: The rl-zoo3 command name followed by its arguments; ``sys.argv[1:]`` if None
    """
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] not in ZOO_COMMANDS:
        print(
            f"usage: sb3-paramact zoo {{{','.join(ZOO_COMMANDS)}}} [rl-zoo3 options]\n"
            f"Runs rl_zoo3.<command> with the algorithms {sorted(ZOO_ALGO_NAMES)} added to --algo.",
            file=sys.stderr if args and args[0] not in ("-h", "--help") else sys.stdout,
        )
        return 0 if args and args[0] in ("-h", "--help") else 2
    command, rest = args[0], args[1:]
    try:
        register_zoo_algos()
        run = getattr(import_extra(f"rl_zoo3.{command}", "zoo", _PURPOSE), command)  # enjoy needs requests
        install_samplers()  # this package was imported before rl-zoo3's tuner, so its import did not
    except MissingExtraError as error:
        return report_missing_extra(_PROG, error)
    saved_argv = sys.argv
    sys.argv = [f"rl_zoo3.{command}", *rest]  # rl-zoo3's commands parse sys.argv themselves
    try:
        run()
    except ImportError as error:
        if not isinstance(error.__cause__, ModuleNotFoundError):
            raise
        # rl-zoo3 re-raises a missing optional package with its pip line (--track: "pip install wandb").
        print(f"{_PROG}: error: {error}", file=sys.stderr)
        return 2
    finally:
        sys.argv = saved_argv
    return 0


if __name__ == "__main__":
    sys.exit(main())
