"""``sb3-paramact export MODEL.zip --format onnx|torchscript --out FILE``: export a saved model's actor."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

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
    parser.add_argument("model", help="model zip written by model.save()")
    parser.add_argument("--format", required=True, choices=FORMATS, help="file format")
    parser.add_argument("--out", required=True, help="file to write (e.g. actor.onnx or actor.pt)")
    parser.add_argument("--vecnormalize", metavar="FILE", help="VecNormalize statistics (.pkl) to bake into the graph")
    parser.add_argument(
        "--activation-params", action="store_true", help="also output the learned k and x0 per actuator"
    )
    parser.add_argument(
        "--channels-last", action="store_true", help="take image observations as (H, W, C), the env's own layout"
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


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit code (0 written and checked, 1 error, 2 bad arguments)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.safe_env and args.vecnormalize:
        parser.error("--vecnormalize reads a pickle, which can run code: it cannot be combined with --safe-env")
    if Path(args.out).is_dir():
        example = Path(args.out) / ("actor.onnx" if args.format == "onnx" else "actor.pt")
        parser.error(f"--out {args.out!r} is a folder; give the file to write, e.g. --out {example}")
    if args.safe_env:
        _check_env_id(parser, args.safe_env)
    from sb3_paramact.export.loading import load_model, load_vec_normalize
    from sb3_paramact.export.writers import ONNX_OPSET, WriteError, export_onnx, export_torchscript, read_metadata

    try:
        model = load_model(args.model, algo=args.algo, safe_env=args.safe_env)
        vec_normalize = load_vec_normalize(args.vecnormalize) if args.vecnormalize else None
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


if __name__ == "__main__":
    sys.exit(main())
