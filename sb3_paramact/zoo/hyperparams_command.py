"""rl-zoo3 glue: the ``sb3-paramact hyperparams`` command, which prints where the packaged YAML files are.

With :mod:`sb3_paramact.zoo.command`, the only modules of the package that may import ``rl_zoo3`` (this one does not
need to: rl-zoo3 reads the files itself). Typical use, after ``pip install "sb3-paramact[zoo]"``::

    python -m rl_zoo3.train --algo ddpg --env Pendulum-v1 --gym-packages sb3_paramact \\
        --conf-file "$(sb3-paramact hyperparams ddpg)"
"""

from __future__ import annotations

import argparse
import sys

import yaml

from sb3_paramact.common.arguments import CommandParser
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.zoo.registry import KNOWN_ALGOS, hyperparams_dir, hyperparams_file, known_envs, load_hyperparams

CLASSIC_SWITCH = f"-params \"policy:'{HEAD_VARIANTS['classic']}'\""
"""What to add to ``python -m rl_zoo3.train ...`` to train the classic baseline (rl-zoo3 ``eval``s the value)."""


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        allow_abbrev=False,
        prog="sb3-paramact hyperparams",
        description=(
            "Print the path of the packaged rl-zoo3 hyperparameter folder, or of the file of each ALGO given "
            "(for rl-zoo3's --conf-file). With --env, print that entry instead. "
            f"The classic baseline is the same entry with {CLASSIC_SWITCH} on the rl-zoo3 command line."
        ),
    )
    parser.add_argument("algos", nargs="*", metavar="ALGO", help=f"one or more of {', '.join(KNOWN_ALGOS)}")
    parser.add_argument("--list", action="store_true", help="list the env ids of each algorithm")
    parser.add_argument("--env", metavar="ENV_ID", help="print the settings of this env id as YAML (one ALGO)")
    parser.add_argument(
        "--variant",
        choices=sorted(HEAD_VARIANTS),
        help="actor variant of the settings printed with --env (default: param)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``sb3-paramact hyperparams``; returns the process exit code.

    :param argv: Arguments after the command name; ``sys.argv[1:]`` if None
    """
    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    unknown = [algo for algo in args.algos if algo not in KNOWN_ALGOS]
    if unknown:
        parser.error(f"unknown ALGO {unknown}; choose from {list(KNOWN_ALGOS)}")
    if args.variant is not None and args.env is None:
        parser.error("--variant only applies with --env")
    if args.env is not None:
        if len(args.algos) != 1:
            parser.error("--env needs exactly one ALGO")
        try:
            settings = load_hyperparams(args.algos[0], args.env, args.variant or "param")
        except ValueError as error:
            parser.error(str(error))
        print(yaml.safe_dump({args.env: dict(settings)}, sort_keys=False), end="")
        return 0
    if args.list:
        for algo in args.algos or KNOWN_ALGOS:
            print(f"{algo}: {' '.join(known_envs(algo))}")
        return 0
    if not args.algos:
        print(hyperparams_dir())
    for algo in args.algos:
        print(hyperparams_file(algo))
    return 0


if __name__ == "__main__":
    sys.exit(main())
