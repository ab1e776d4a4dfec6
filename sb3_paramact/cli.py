"""The ``sb3-paramact`` command: dispatches ``sb3-paramact <command> ...`` to the module of that command."""

from __future__ import annotations

import importlib
import os
import signal
import sys

from sb3_paramact import _starting
from sb3_paramact.common.arguments import usage_error
from sb3_paramact.common.extras import extra_error, report_missing_extra

# command -> (module exposing ``main(argv: list[str] | None) -> int``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "compare": (
        "sb3_paramact.experiments.compare.command",
        "train actor variants (the paper's head, its baseline, MlpPolicy, CAPS) side by side with DDPG, TD3, "
        "SAC, TQC or CrossQ and report the paper's tables",
    ),
    "adapt": (
        "sb3_paramact.experiments.adapt.command",
        "change the actuators of a trained DDPG, TD3, SAC, TQC or CrossQ model and measure how each variant adapts",
    ),
    "export": (
        "sb3_paramact.export.command",
        "export a saved model's actor (head and action bounds included) to ONNX or TorchScript",
    ),
    "hyperparams": (
        "sb3_paramact.zoo.hyperparams_command",
        "print the packaged rl-zoo3 hyperparameter files (paths, env ids, settings)",
    ),
    "tuned": (
        "sb3_paramact.zoo.tuned_command",
        "write the best trial of an rl-zoo3 --optimize study as an rl-zoo3 hyperparameter entry (for --conf-file)",
    ),
    "zoo": (
        "sb3_paramact.zoo.command",
        "run rl-zoo3's train or enjoy with the CAPS algorithms (caps_ddpg, caps_sac, caps_td3, caps_tqc) added",
    ),
}


def _usage() -> str:
    lines = ["usage: sb3-paramact [--version] <command> [options]", "", "commands:"]
    lines += [f"  {name:<12} {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "Run 'sb3-paramact <command> --help' for the options of a command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run ``sb3-paramact``; returns the process exit code.

    A reader that closes the output early (``sb3-paramact compare --plan FILE | head``) ends the command quietly
    with the shell's SIGPIPE status, 141, instead of a traceback.
    """
    try:
        return _dispatch(sys.argv[1:] if argv is None else argv)
    except BrokenPipeError:
        _silence_stdout()
        return 128 + signal.SIGPIPE


def _silence_stdout() -> None:
    """Point stdout at the null device, so that the interpreter's final flush cannot fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def _dispatch(args: list[str]) -> int:
    """Run the command named by ``args[0]`` with the rest of ``args``."""
    if not args:
        print(_usage(), file=sys.stderr)
        print(usage_error("sb3-paramact", "a command is required"), file=sys.stderr)
        return 2
    if args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if args[0] == "--version":
        from sb3_paramact import __version__

        print(f"sb3-paramact {__version__}")
        return 0
    if args[0] not in COMMANDS:
        print(
            usage_error("sb3-paramact", f"unknown command {args[0]!r}; choose one of {sorted(COMMANDS)}"),
            file=sys.stderr,
        )
        return 2
    prog = f"sb3-paramact {args[0]}"
    try:
        module = importlib.import_module(COMMANDS[args[0]][0])
        _starting.release()  # started: from here on each command handles Ctrl-C itself
        return int(module.main(args[1:]) or 0)
    except ModuleNotFoundError as error:
        missing = extra_error(error, "this command")
        if missing is None:
            raise
        return report_missing_extra(prog, missing)


if __name__ == "__main__":
    sys.exit(main())
