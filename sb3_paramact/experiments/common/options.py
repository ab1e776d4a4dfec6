"""The command-line conventions ``compare`` and ``adapt`` share: same flag, same meaning, same parsing."""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from sb3_paramact.algorithms import algorithm_extra_error
from sb3_paramact.experiments.common.backends import BACKENDS


def positive_int(name: str) -> Callable[[str], int]:
    """An argparse ``type`` accepting integers >= 1, with an error that names ``name``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {text!r}") from None
        if value <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {value}")
        return value

    return parse


def parse_algo(text: str) -> str:
    """``--algo``: the name as given, refused with the pip line when its extra is missing (``tqc``: sb3-contrib).

    argparse checks the choices after this; a name that needs no extra gets its "invalid choice" there.
    """
    missing = algorithm_extra_error(text)
    if missing is not None:
        raise argparse.ArgumentTypeError(str(missing))
    return text


def parse_seeds(text: str) -> tuple[int, ...]:
    """``--seeds``: a count ``N`` (seeds ``0 .. N-1``) or a comma list of distinct seeds (``1,2,3``)."""
    parts = [part.strip() for part in text.split(",") if part.strip()]
    try:
        values = [int(part) for part in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--seeds takes a count N (seeds 0..N-1) or a comma list of seeds such as 1,2,3; got {text!r}"
        ) from None
    if not values or any(v < 0 for v in values) or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"--seeds must be a count >= 1 or distinct seeds >= 0, got {text!r}")
    if "," in text:
        return tuple(values)
    if values[0] == 0:
        raise argparse.ArgumentTypeError("--seeds 0 asks for no seed; give a count >= 1 or a list such as 0,")
    return tuple(range(values[0]))


class SettingLoader(yaml.SafeLoader):
    """PyYAML's safe loader, but reading scientific notation as YAML 1.2 does: ``1e-3`` and ``1.0e3`` are floats.

    YAML 1.1 (PyYAML's default) wants a dot and a signed exponent (``1.0e-3``) and reads ``1e-3`` as a string.
    """


SettingLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_setting_value(text: str) -> Any:
    """A user's YAML value read with :class:`SettingLoader` (``1e-3`` is a float).

    :param text: The YAML text, e.g. ``1e-3`` or ``{k_range: [0.1, 1e4]}``
    :raises yaml.YAMLError: if it is not valid YAML
    """
    return yaml.load(text, Loader=SettingLoader)  # a SafeLoader: builds plain values only


def parse_setting(text: str) -> tuple[str, Any]:
    """``--set KEY=VALUE`` with VALUE in YAML, e.g. ``learning_starts=500`` or ``policy_kwargs={net_arch: [64]}``.

    Scientific notation is a number, as in YAML 1.2 (``learning_rate=1e-3``).
    """
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--set takes KEY=VALUE (VALUE in YAML), got {text!r}")
    try:
        return key, load_setting_value(value)
    except yaml.YAMLError as error:
        problem = getattr(error, "problem", None) or type(error).__name__
        raise argparse.ArgumentTypeError(f"--set {key}: {value!r} is not valid YAML ({problem})") from None


def parse_variants(values: Sequence[str], allowed: Sequence[str]) -> tuple[str, ...]:
    """``--variants``: names separated by spaces or commas, each one of ``allowed``, no repeats."""
    names = [name.strip() for value in values for name in value.split(",") if name.strip()]
    bad = [name for name in names if name not in allowed]
    if bad or not names or len(set(names)) != len(names):
        raise ValueError(f"--variants must be distinct names among {sorted(allowed)}, got {list(values)}")
    return tuple(names)


SEED_HINT = "--seed is not an option: one seed is --seeds 3, (a comma list); --seeds N means N seeds 0..N-1"
"""The answer to ``--seed``: the commands take ``--seeds`` (a count or a comma list)."""


class _RefuseSeed(argparse.Action):
    """``--seed`` (rl-zoo3's option for one seed): refused with :data:`SEED_HINT`."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: Any, values: Any, option_string: Any = None) -> None:
        parser.error(SEED_HINT)


def add_shared_options(
    parser: argparse.ArgumentParser, algos: Sequence[str], presets: Sequence[str], variants: Sequence[str]
) -> None:
    """Add the options both commands take; a value left out comes from the preset (``None`` here)."""
    parser.add_argument("--preset", choices=sorted(presets), help="named settings (default: %(default)s)")
    parser.add_argument("--algo", type=parse_algo, choices=list(algos), help="algorithm (default: the preset's)")
    parser.add_argument("--variants", nargs="+", help=f"actor variants among {list(variants)}")
    parser.add_argument(
        "--seeds", type=parse_seeds, help="a count N (seeds 0..N-1) or a comma list of seeds (default: the preset's)"
    )
    parser.add_argument("--seed", nargs="?", action=_RefuseSeed, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    parser.add_argument("--n-timesteps", type=positive_int("--n-timesteps"), help="training budget per model")
    parser.add_argument(
        "--eval-episodes", type=positive_int("--eval-episodes"), help="episodes per evaluation during training"
    )
    parser.add_argument("--max-steps", type=positive_int("--max-steps"), help="cap on each evaluation episode")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        type=parse_setting,
        default=[],
        metavar="KEY=VALUE",
        help="override a registry setting, e.g. --set learning_starts=500 "
        "--set 'policy_kwargs={net_arch: [64, 64]}' (repeatable; VALUE is YAML)",
    )
    parser.add_argument(
        "--workers", type=positive_int("--workers"), help="runs at once (local backend; default: cores)"
    )
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="where runs execute (default: local)")
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local one)")
    parser.add_argument("--out", type=Path, help="output folder (default: results/<command>-<preset>)")


def check_out_dir(path: Path, option: str = "--out") -> Path:
    """Create the output folder, or raise ValueError naming it (and ``option``) when that is impossible."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {str(path)!r} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"{option} {str(path)!r} cannot be created: {error.strerror or error}") from None
    return path


def portable_argv(argv: Sequence[str], cwd: Path | None = None) -> list[str]:
    """``argv`` as a record keeps it: each absolute path inside ``cwd`` (default: the working directory) made
    relative to it, alone or as an ``--option=PATH`` value, so that a record does not name the machine's folders.

    Paths outside ``cwd`` and everything else stay as given.
    """
    base = (cwd or Path.cwd()).resolve()

    def portable(text: str) -> str:
        path = Path(text)
        if not path.is_absolute():
            return text
        try:
            return path.resolve().relative_to(base).as_posix() or "."
        except ValueError:
            return text

    kept = []
    for token in argv:
        name, equals, value = token.partition("=")
        kept.append(f"{name}={portable(value)}" if equals and name.startswith("--") else portable(token))
    return kept
