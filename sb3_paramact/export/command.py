"""``sb3-paramact export MODEL.zip --format onnx|torchscript --out FILE``: export a saved model's actor."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sb3_paramact.common.arguments import CommandParser

FORMATS: tuple[str, ...] = ("onnx", "torchscript")


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser."""
    parser = CommandParser(
        allow_abbrev=False,
        prog="sb3-paramact export",
        description=(
            "Export the deterministic actor of a saved TD3/DDPG/SAC/TQC/CrossQ model, with SB3's preprocessing, "
            "the head and the map to the action bounds, so that its output equals "
            "model.predict(obs, deterministic=True). The file is checked against predict after writing."
        ),
    )
    parser.add_argument(
        "model",
        help="model zip written by model.save(); loading it unpickles it, which can run code from the file, "
        "as TD3.load does: for a file of unknown origin use --safe-env",
    )
    parser.add_argument("--format", required=True, choices=FORMATS, help="file format")
    parser.add_argument(
        "--out", required=True, help="file to write (e.g. actor.onnx or actor.pt); not the model or --vecnormalize file"
    )
    parser.add_argument(
        "--vecnormalize",
        metavar="FILE",
        help="VecNormalize statistics (.pkl from VecNormalize.save) to bake into the graph; read without running "
        "code from the file (only its statistics and settings; a file naming any other class is refused)",
    )
    parser.add_argument(
        "--activation-params", action="store_true", help="also output the learned k and x0 per actuator"
    )
    parser.add_argument(
        "--channels-last",
        action="store_true",
        help="take image observations as (H, W, C), the env's own layout (models with image observations only)",
    )
    parser.add_argument(
        "--algo", help="algorithm of the model (td3, ddpg, sac, tqc, crossq); read off the file by default"
    )
    parser.add_argument(
        "--safe-env",
        metavar="ENV_ID",
        help="load without unpickling (for a file of unknown origin; needs --algo): the env whose spaces the model has",
    )
    parser.add_argument("--no-check", action="store_true", help="skip the comparison with predict after export")
    return parser


def _check_env_id(parser: argparse.ArgumentParser, env_id: str) -> None:
    """``parser.error`` unless ``env_id`` is registered with gymnasium (gymnasium's hint, "Did you mean", included)."""
    import gymnasium as gym

    try:
        gym.spec(env_id)
    except (gym.error.Error, ImportError) as error:
        hint = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        parser.error(
            f"--safe-env {env_id!r} is not a registered gymnasium environment id ({hint}); "
            "gymnasium.pprint_registry() lists the ids"
        )


def _check_out(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``parser.error`` if ``--out`` is a folder or an input file (also through a link), before anything runs."""
    out = Path(args.out)
    if out.is_dir():
        example = out / ("actor.onnx" if args.format == "onnx" else "actor.pt")
        parser.error(f"--out {args.out!r} is a folder; give the file to write, e.g. --out {example}")
    for option, given in (("the model", args.model), ("the --vecnormalize", args.vecnormalize)):
        if given is not None and _same_file(out, Path(given)):
            parser.error(f"--out {args.out!r} is {option} file {given!r}, an input: give another file to write")


def _same_file(first: Path, second: Path) -> bool:
    """Whether two paths name one file: the same resolved path, or (both existing) the same inode (a hard link)."""
    if first.resolve() == second.resolve():
        return True
    try:
        return os.path.samefile(first, second)
    except OSError:  # one of them does not exist (yet)
        return False


def _check_channels_last(parser: argparse.ArgumentParser, model: Any) -> None:
    """``parser.error`` if ``--channels-last`` is given for a model without image observations it could transpose."""
    from sb3_paramact.export.graph import transposable_images

    space = model.policy.observation_space
    if not transposable_images(space):
        parser.error(
            "--channels-last applies to image observations only (channel-first uint8 images, which the file would "
            f"take as (H, W, C)); this model observes {space}: leave the option out"
        )


def _export(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """Load, export and report; returns the exit code (1 on an error in the files)."""
    from sb3_paramact.export.loading import load_model, load_vec_normalize
    from sb3_paramact.export.writers import ONNX_OPSET, WriteError, export_onnx, export_torchscript, read_metadata

    try:
        vec_normalize = load_vec_normalize(args.vecnormalize) if args.vecnormalize else None
        model = load_model(args.model, algo=args.algo, safe_env=args.safe_env)
        if args.channels_last:
            _check_channels_last(parser, model)
        export = export_onnx if args.format == "onnx" else export_torchscript
        path = export(
            model,
            args.out,
            vec_normalize=vec_normalize,
            activation_params=args.activation_params,
            channels_last=args.channels_last,
            check=not args.no_check,
        )
    except (FileNotFoundError, ImportError, RuntimeError, TypeError, ValueError, WriteError) as error:
        print(f"sb3-paramact export: error: {error}", file=sys.stderr)
        return 1
    meta = read_metadata(path)
    inputs = ", ".join(f"{i['name']} {tuple(i['shape'])} {i['dtype']}" for i in meta["inputs"])
    opset = f", opset {ONNX_OPSET}" if args.format == "onnx" else ""
    checked = "not checked" if args.no_check else "equal to predict"
    print(f"wrote {path} ({args.format}{opset}; inputs: {inputs}; outputs: {', '.join(meta['outputs'])}; {checked})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit code (0 written and checked, 1 error, 2 bad arguments, 130 interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_out(parser, args)
    out = Path(args.out)
    before = _stamp(out)
    with _exit_on_signals(out, before):
        try:
            if args.safe_env:
                _check_env_id(parser, args.safe_env)
            return _export(parser, args)
        except KeyboardInterrupt:  # raised by the caller's own handler: the signal handler is not installed
            print(_interrupted(signal.SIGINT, out, before), file=sys.stderr)
            return 128 + signal.SIGINT


#: The signals that end the command: Ctrl-C, and ``kill``'s default.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def _exit_on_signals(out: Path, before: tuple[int, int] | None) -> Iterator[None]:
    """On :data:`STOP_SIGNALS`: remove the temporary file being written, say so in one line, exit ``128 + signum``.

    The handler exits the process itself: a ``KeyboardInterrupt`` raised at an arbitrary point is lost in an
    importlib weakref callback, or aborts the process inside a C++ extension's import (both seen here). A signal
    the parent ignores (a background job's SIGINT) stays ignored; off the main thread nothing is installed.
    """

    def handler(signum: int, frame: object) -> None:
        writers = sys.modules.get("sb3_paramact.export.writers")  # not imported yet: no file is being written
        if writers is not None:
            writers.remove_temporary_files()
        with contextlib.suppress(OSError):  # a closed stderr must not keep the process alive
            print(_interrupted(signum, out, before), file=sys.stderr, flush=True)
        os._exit(128 + signum)

    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for stop in STOP_SIGNALS:
            if signal.getsignal(stop) is not signal.SIG_IGN:
                previous[stop] = signal.signal(stop, handler)
    try:
        yield
    finally:
        for stop, old in previous.items():
            signal.signal(stop, old)


def _interrupted(signum: int, out: Path, before: tuple[int, int] | None) -> str:
    """The one line that says the command was stopped, and whether ``out`` was written."""
    outcome = f"{out} was already written" if _stamp(out) != before else f"nothing written to {out}"
    return f"sb3-paramact export: interrupted ({signal.Signals(signum).name}): {outcome}"


def _stamp(path: Path) -> tuple[int, int] | None:
    """What tells a file replaced at ``path``: its inode and modification time, ``None`` when there is none."""
    try:
        info = path.stat()
    except OSError:
        return None
    return info.st_ino, info.st_mtime_ns


if __name__ == "__main__":
    sys.exit(main())
