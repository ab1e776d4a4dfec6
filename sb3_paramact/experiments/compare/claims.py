"""The claims the comparison tests: one primary measure, a direction and a size per env and pair, declared in a
claims file (YAML, docs/claims.md).

The report's verdicts and ``compare --until-decided`` both read a :class:`ClaimSet`: the paper's claims
(:data:`PAPER_CLAIMS_FILE`, shipped with the package) unless ``compare --claims FILE`` gives another. A claim's
measure, size and looks are fixed before the seeds its verdict rests on; ``declared`` and ``seen`` say when,
and which seeds had run by then.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sb3_paramact.common.atomic import atomic_write_text
from sb3_paramact.experiments.common.variants import HEAD_OPTIONS, VARIANTS, NamedVariant, head_family
from sb3_paramact.experiments.sequential import SIDES, Design
from sb3_paramact.zoo.registry import read_conf_file

#: Per-seed measures a claim can rest on (keys of the report's per-variant summary), with their names.
MEASURES: dict[str, str] = {
    "seed_scores": "test reward",
    "seed_caps_sm": "CAPS smoothness Sm",
    "seed_mean_abs_delta": "mean abs action change per step",
}
#: A claims file's words for a claim's direction.
DIRECTIONS: dict[str, int] = {"higher": 1, "lower": -1}
#: The paper's claims, read when ``compare`` is given no ``--claims`` file.
PAPER_CLAIMS_FILE = Path(__file__).with_name("paper-claims.yaml")


@dataclass(frozen=True)
class Claim:
    """A claimed difference ``new - baseline`` of one per-seed measure on one env, and its looks.

    :param env_id: The environment
    :param new: The variant claimed better
    :param baseline: The variant it is compared with
    :param measure: The primary measure, a key of :data:`MEASURES` (one score per training seed)
    :param direction: +1 when the claim is that ``new`` scores higher, -1 lower
    :param size: The claimed size of the difference, positive, in the measure's units
    :param source: Where the claim and its size come from
    :param first: Seeds per variant at the first look
    :param round: Seeds per variant added between looks
    :param max_seeds: Seeds per variant at the last look
    :param declared: When the claim was declared and on which grid
    :param seen: Seeds per variant of that grid that had run when it was declared (seeds ``0`` to ``seen - 1``)
    :param sides: The spending convention of its looks (:data:`~sb3_paramact.experiments.sequential.SIDES`)
    :param paired: Whether its looks pair seed ``i`` of both variants (paired t intervals), declared with it
    :param sd: The seed-to-seed sd expected (for ``compare --plan``), or None
    :param run_seconds: The expected seconds of one run (for ``compare --plan``), or None
    """

    env_id: str
    new: str
    baseline: str
    measure: str
    direction: int
    size: float
    source: str
    first: int = 5
    round: int = 5
    max_seeds: int = 30
    declared: str = ""
    seen: int = 0
    sides: str = "two-sided"
    paired: bool = False
    sd: float | None = field(default=None, compare=False, repr=False)
    run_seconds: float | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.measure not in MEASURES or self.direction not in (1, -1) or not self.size > 0 or self.seen < 0:
            raise ValueError(
                f"a claim needs a measure of {list(MEASURES)}, direction +1 or -1, size > 0, seen >= 0: {self}"
            )

    @property
    def pair(self) -> str:
        return f"{self.new} vs {self.baseline}"

    @property
    def claimed_difference(self) -> float:
        """The claimed ``new - baseline``, signed."""
        return self.direction * self.size

    def design(self, level: float) -> Design:
        """The claim's looks at two-sided ``level`` (its share of the family's)."""
        return Design(self.first, self.round, self.max_seeds, level, self.sides, self.paired)


@dataclass(frozen=True)
class ClaimSet:
    """The claims of one grid, the family-wise level they share and the variants they name.

    :param claims: The claims, in report order
    :param family_level: The family-wise level, split equally over a report's claims (Bonferroni)
    :param variants: Name -> a variant the file defines (:class:`NamedVariant`)
    :param path: The file it was read from (None: made in code)
    :param sha256: The file's checksum ("" when made in code)
    :param text: The file's text, as read
    """

    claims: tuple[Claim, ...]
    family_level: float = 0.05
    variants: Mapping[str, NamedVariant] = field(default_factory=dict)
    path: Path | None = None
    sha256: str = ""
    text: str = field(default="", repr=False)

    def claim_for(self, env_id: str, new: str, baseline: str) -> Claim | None:
        """The declared claim of ``new`` against ``baseline`` on ``env_id``, if any."""
        return next((c for c in self.claims if (c.env_id, c.new, c.baseline) == (env_id, new, baseline)), None)


class ClaimsFileError(ValueError):
    """A claims file that cannot be read or that breaks the format: one line naming the file and the field."""


def _fail(path: Path, where: str, message: str) -> ClaimsFileError:
    return ClaimsFileError(f"--claims {path}: {where} {message}")


def _mapping(path: Path, where: str, value: Any, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
    if not isinstance(value, dict):
        raise _fail(path, where, f"must be a mapping with the keys {list(required + optional)}, got {value!r}")
    unknown = sorted(str(key) for key in value if key not in required + optional)
    if unknown:
        raise _fail(path, where, f"has unknown keys {unknown}; allowed: {list(required + optional)}")
    missing = [key for key in required if key not in value]
    if missing:
        raise _fail(path, where, f"lacks {missing} (required: {list(required)})")
    return value


def _number(path: Path, where: str, value: Any, low: float, high: float | None = None) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and value > low
    if not ok or (high is not None and not value < high):
        bound = f"between {low} and {high} (exclusive)" if high is not None else f"a number > {low}"
        raise _fail(path, where, f"must be {bound}, got {value!r}")
    return float(value)


def _whole(path: Path, where: str, value: Any, low: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise _fail(path, where, f"must be a whole number >= {low}, got {value!r}")
    return value


def _choice(path: Path, where: str, value: Any, allowed: list[Any]) -> Any:
    if not any(value == choice and type(value) is type(choice) for choice in allowed):
        raise _fail(path, where, f"must be one of {allowed}, got {value!r}")
    return value


def _text(path: Path, where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _fail(path, where, f"must be a non-empty string, got {value!r}")
    return value


_CLAIM_KEYS = ("env", "new", "baseline", "measure", "direction", "size", "paired", "max_seeds")
_CLAIM_OPTIONAL = ("first", "round", "sides", "source", "declared", "seen", "sd", "run_seconds")
_VARIANT_KEYS = ("base", "head", "settings", "label", "conf_file")


def _variant(path: Path, name: Any, value: Any) -> NamedVariant:
    where = f"variants.{name}"
    if not isinstance(name, str) or not name or any(c in name for c in " ,/\\:") or name.startswith("-"):
        raise _fail(path, "variants", f"names must be strings without spaces, commas, slashes or colons, got {name!r}")
    if name in VARIANTS:
        raise _fail(path, where, f"is a built-in variant's name; choose another than {sorted(VARIANTS)}")
    entry = _mapping(path, where, value, ("base",), _VARIANT_KEYS[1:])
    base = _choice(path, f"{where}.base", entry["base"], sorted(VARIANTS))
    head = entry.get("head") or {}
    allowed = list(HEAD_OPTIONS[head_family(base)])
    if not isinstance(head, dict) or any(key not in allowed for key in head):
        raise _fail(path, f"{where}.head", f"takes the head options {allowed} of base {base!r}, got {head!r}")
    settings = entry.get("settings") or {}
    if not isinstance(settings, dict) or "policy" in settings:
        raise _fail(
            path, f"{where}.settings", f"must be a mapping of rl-zoo3 settings other than policy, got {settings!r}"
        )
    label = _text(path, f"{where}.label", entry["label"]) if "label" in entry else name
    conf: dict[str, dict[str, Any]] = {}
    if "conf_file" in entry:
        conf_path = path.parent / _text(path, f"{where}.conf_file", entry["conf_file"])
        try:
            conf = read_conf_file(conf_path)
        except ValueError as error:
            raise _fail(path, f"{where}.conf_file", f"(an rl-zoo3 hyperparameter file): {error}") from None
    return NamedVariant(base, dict(head), dict(settings), label, conf)


def _claim(path: Path, k: int, value: Any, variants: list[str]) -> Claim:
    where = f"claims[{k}]"
    entry = _mapping(path, where, value, _CLAIM_KEYS, _CLAIM_OPTIONAL)
    new = _choice(path, f"{where}.new", entry["new"], variants)
    baseline = _choice(path, f"{where}.baseline", entry["baseline"], [v for v in variants if v != new])
    first = _whole(path, f"{where}.first", entry.get("first", 5), 2)
    max_seeds = _whole(path, f"{where}.max_seeds", entry["max_seeds"], first)
    optional = {key: _number(path, f"{where}.{key}", entry[key], 0) for key in ("sd", "run_seconds") if key in entry}
    return Claim(
        env_id=_text(path, f"{where}.env", entry["env"]),
        new=new,
        baseline=baseline,
        measure=_choice(path, f"{where}.measure", entry["measure"], list(MEASURES)),
        direction=DIRECTIONS[_choice(path, f"{where}.direction", entry["direction"], list(DIRECTIONS))],
        size=_number(path, f"{where}.size", entry["size"], 0),
        source=_text(path, f"{where}.source", entry["source"]) if "source" in entry else str(path),
        first=first,
        round=_whole(path, f"{where}.round", entry.get("round", 5), 1),
        max_seeds=max_seeds,
        declared=_text(path, f"{where}.declared", entry["declared"]) if "declared" in entry else "",
        seen=_whole(path, f"{where}.seen", entry.get("seen", 0), 0),
        sides=_choice(path, f"{where}.sides", entry.get("sides", "two-sided"), list(SIDES)),
        paired=_choice(path, f"{where}.paired", entry["paired"], [True, False]),
        **optional,
    )


def parse_claims(path: Path, text: str) -> ClaimSet:
    """The claim set of a claims file's ``text``, validated.

    :raises ClaimsFileError: one line naming the file, the field and the values it allows
    """
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ClaimsFileError(f"--claims {path}: not YAML: {' '.join(str(error).split())}") from None
    data = _mapping(path, "the file", data, ("claims",), ("family_level", "variants"))
    level = _number(path, "family_level", data.get("family_level", 0.05), 0, 1)
    given = data.get("variants") or {}
    if not isinstance(given, dict):
        raise _fail(path, "variants", f"must map each name to a base and settings, got {given!r}")
    variants = {name: _variant(path, name, value) for name, value in given.items()}
    if not isinstance(data["claims"], list):
        raise _fail(path, "claims", f"must be a list of claims, got {data['claims']!r}")
    names = [*VARIANTS, *variants]
    claims = tuple(_claim(path, k, value, names) for k, value in enumerate(data["claims"]))
    pairs = [(c.env_id, c.new, c.baseline) for c in claims]
    twice = sorted({pair for pair in pairs if pairs.count(pair) > 1})
    if twice:
        raise _fail(path, "claims", f"declare one claim per env and pair; {twice[0]} is declared more than once")
    return ClaimSet(claims, level, variants, path, _sha256(text), text)


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def read_claims(path: Path) -> ClaimSet:
    """The claim set of the claims file at ``path``.

    :raises ClaimsFileError: if it cannot be read or breaks the format
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ClaimsFileError(f"--claims {path}: cannot be read: {error}") from None
    return parse_claims(Path(path), text)


#: The copy of a grid's claims file in its ``--out`` folder, and the file holding the copy's checksum.
CLAIMS_COPY, CLAIMS_CHECKSUM = "claims.yaml", "claims.yaml.sha256"


def pin_claims(out_dir: Path, claims: ClaimSet | None, write: bool = True) -> None:
    """Keep a grid's claims fixed: copy the claims file into ``out_dir`` with its checksum at the grid's first
    use, and refuse a later use with other claims, a changed copy, or none.

    :param claims: The ``--claims`` file's claims, or None when the command has none (the shipped claims)
    :param write: Copy the file when the folder holds none yet (``--report-only`` only checks)
    :raises ClaimsFileError: naming the files and what differs
    """
    copy, checksum = out_dir / CLAIMS_COPY, out_dir / CLAIMS_CHECKSUM
    if not copy.exists() and not checksum.exists():
        if claims is not None and write:
            atomic_write_text(copy, claims.text)
            atomic_write_text(checksum, f"{claims.sha256}  {CLAIMS_COPY}\n")
        return
    try:
        recorded = checksum.read_text(encoding="utf-8").split()[0]
        actual = _sha256(copy.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, IndexError) as error:
        raise ClaimsFileError(f"--claims: {copy} or {checksum} cannot be read ({error}); give a new --out") from None
    if actual != recorded:
        raise ClaimsFileError(
            f"--claims: {copy} was changed after the grid began (sha256 {actual[:12]}, recorded {recorded[:12]} in "
            f"{checksum}): a grid's claims are fixed once declared; restore it, or give a new --out"
        )
    if claims is None:
        raise ClaimsFileError(f"--claims: {out_dir} is a grid of the claims in {copy}; give --claims {copy}")
    if claims.sha256 != recorded:
        raise ClaimsFileError(
            f"--claims {claims.path} differs from the claims this grid began with ({copy}, sha256 {recorded[:12]}): "
            "a grid's claims are fixed once declared; give that file, or a new --out"
        )


_PAPER = read_claims(PAPER_CLAIMS_FILE)
CLAIMS: tuple[Claim, ...] = _PAPER.claims
#: The family-wise level of a report's verdicts: split equally over its claims (Bonferroni).
FAMILY_LEVEL = _PAPER.family_level


def paper_claims() -> ClaimSet:
    """The shipped claims (:data:`CLAIMS` at :data:`FAMILY_LEVEL`), what a grid without ``--claims`` judges."""
    return ClaimSet(CLAIMS, FAMILY_LEVEL, {}, PAPER_CLAIMS_FILE, _PAPER.sha256)


def claim_for(env_id: str, new: str, baseline: str) -> Claim | None:
    """The shipped claim of ``new`` against ``baseline`` on ``env_id``, if any."""
    return paper_claims().claim_for(env_id, new, baseline)
