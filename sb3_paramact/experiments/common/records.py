"""Run records: one JSON file per finished run, checksummed, written atomically, with the files it vouches for.

A record is finished exactly when its file exists and verifies: it parses, carries the current
:data:`SCHEMA`, its checksum matches its content, it has the fields its kind requires, and every file it
lists exists inside the output folder with the recorded SHA-256, and its numbers agree with each other where a
kind can cross-check them (:data:`RunStore.checks`). Anything else is damaged: :meth:`RunStore.verify` says why, and
:meth:`RunStore.quarantine` moves it aside (``<name>.damaged``) so that the run is done again.

A record may also list *artifacts* (e.g. a trained model): files it vouches for when present but does
not need, so that a checkout which leaves large ones out of git still holds the finished run. An
artifact that is present must match its SHA-256; :meth:`RunStore.artifact` finds one and says clearly
when it is absent.

A record names its files relative to the output folder: an absolute path, a ``..`` or a symbolic link that
leads out of the folder makes it damaged, so that verifying reads nothing outside the folder. The checksum
detects damage (a truncated or edited file), not forgery: whoever edits a record can recompute it, which is
why the numbers are also cross-checked against each other and against the run's files.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import stat
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from sb3_paramact.common.atomic import atomic_write_bytes, atomic_write_text

#: Version of the record layout; a record of another version counts as damaged (and its run is redone).
SCHEMA = 1
#: Fields every record has, whatever its kind.
COMMON_FIELDS: tuple[str, ...] = ("schema", "kind", "run_id", "config", "versions", "machine", "files", "checksum")


def sha256(content: bytes) -> str:
    """The hex SHA-256 of ``content``."""
    return hashlib.sha256(content).hexdigest()


_NODE_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
)


def _node_kind(mode: int) -> str:
    return next((name for test, name in _NODE_KINDS if test(mode)), "not a regular file")


class NotRegularFile(OSError):
    """A path that is a FIFO, a device, a socket or a folder where a regular file is wanted."""


def read_regular(path: Path) -> bytes:
    """The bytes of ``path``, refusing anything but a regular file before reading (a FIFO would block).

    The file is opened without blocking and checked through its descriptor, so it cannot be swapped between
    the check and the read.

    :raises NotRegularFile: naming the path and what it is
    :raises OSError: if it cannot be opened or read (e.g. ``FileNotFoundError``)
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    with os.fdopen(fd, "rb") as handle:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise NotRegularFile(f"{path} is {_node_kind(mode)}, not a regular file")
        return handle.read()


def check_regular_file(path: Path, option: str) -> None:
    """Check, without opening it, that ``path`` (given with ``option``) is a regular file.

    :raises ValueError: naming ``option`` and the path, if it is absent or not a regular file
    """
    try:
        mode = os.stat(path).st_mode
    except OSError as error:
        raise ValueError(f"{option} {str(path)!r} cannot be read: {error.strerror or error}") from None
    if not stat.S_ISREG(mode):
        raise ValueError(f"{option} {str(path)!r} is {_node_kind(mode)}, not a regular file")


def inside(root: Path, relative: Any) -> Path:
    """``root / relative``, if that path stays inside ``root`` once symbolic links are followed.

    :raises ValueError: for a path that is not a relative one without ``..`` or that leads out of ``root``
    """
    if not isinstance(relative, str) or not relative:
        raise ValueError(f"{relative!r} is not a relative path")
    if PurePosixPath(relative).is_absolute() or PureWindowsPath(relative).anchor:
        raise ValueError(f"{relative!r} is an absolute path, not one inside the folder")
    if ".." in PurePosixPath(relative.replace("\\", "/")).parts:
        raise ValueError(f"{relative!r} goes up with '..', out of the folder")
    path = root / relative
    base = root.resolve()
    if not path.resolve().is_relative_to(base):
        raise ValueError(f"{relative!r} leads out of the folder (through a symbolic link)")
    return path


def _canonical(record: dict[str, Any]) -> bytes:
    body = {key: value for key, value in record.items() if key != "checksum"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), default=jsonable).encode("utf-8")


def jsonable(value: Any) -> Any:
    """JSON fallback for numpy scalars and arrays, paths and classes."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


def make_record(
    kind: str,
    run_id: str,
    config: dict[str, Any],
    result: dict[str, Any],
    files: dict[str, bytes],
    versions: dict[str, str],
    machine: dict[str, Any],
    artifacts: dict[str, bytes] | None = None,
) -> dict[str, Any]:
    """A finished run's record: its result fields beside the common ones, and the checksums of its files.

    :param kind: What ran (e.g. ``"compare-run"``, ``"adapt-cell"``); decides the required result fields
    :param run_id: The run's id (the record's file name)
    :param config: The run's full configuration
    :param result: What the run measured (top-level fields of the record)
    :param files: Relative path (to the output folder) -> content of each file the run produced
    :param versions: Library versions (:func:`~sb3_paramact.experiments.common.machine.library_versions`)
    :param machine: The machine (:func:`~sb3_paramact.experiments.common.machine.machine_info`)
    :param artifacts: Relative path -> content of each file the record vouches for but does not need
    """
    clash = sorted(set(result) & set(COMMON_FIELDS))
    if clash:
        raise ValueError(f"result fields {clash} clash with the record's own fields")
    record: dict[str, Any] = {
        **result,
        "schema": SCHEMA,
        "kind": kind,
        "run_id": run_id,
        "config": config,
        "versions": versions,
        "machine": machine,
        "files": {relative: sha256(content) for relative, content in sorted(files.items())},
    }
    if artifacts:
        overlap = sorted(set(artifacts) & set(files))
        if overlap:
            raise ValueError(f"{overlap} are listed both as files and as artifacts")
        record["artifacts"] = {relative: sha256(content) for relative, content in sorted(artifacts.items())}
    # Round-trip through JSON so that the checksum is of what a reader will see.
    record = json.loads(json.dumps(record, default=jsonable))
    record["checksum"] = sha256(_canonical(record))
    return record


@dataclass(frozen=True)
class Damage:
    """A record that does not verify: its file and why."""

    path: Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


#: A kind's cross-check of a record's numbers (see :class:`RunStore`).
Consistency = Callable[[dict[str, Any], Path], "str | None"]


class RunStore:
    """Finished runs: records in ``<root>/records/<run_id>.json``, their files anywhere under ``root``.

    :param root: The output folder
    :param required: Kind -> result fields a record of that kind must have
    :param checks: Kind -> a function of a record (already checked for its fields and files) and the root that
        says what in it disagrees (None: nothing), e.g. a mean that is not the mean of its episodes
    """

    def __init__(
        self,
        root: Path | str,
        required: dict[str, tuple[str, ...]] | None = None,
        checks: dict[str, Consistency] | None = None,
    ) -> None:
        self.root = Path(root)
        self.records_dir = self.root / "records"
        self.required = required or {}
        self.checks = checks or {}

    def path(self, run_id: str) -> Path:
        """The record file of ``run_id``."""
        if not run_id or "/" in run_id or run_id.startswith("."):
            raise ValueError(f"run_id must be a non-empty file name without '/', got {run_id!r}")
        return self.records_dir / f"{run_id}.json"

    def verify(self, run_id: str) -> Damage | None:
        """None if ``run_id`` has a record that verifies (see the module's docstring), else what is wrong.

        A run without any record file is not damaged: it is not finished; use :meth:`is_done`.
        """
        path = self.path(run_id)
        try:
            record = json.loads(read_regular(path).decode("utf-8"))
        except FileNotFoundError:
            return Damage(path, "no record")
        except NotRegularFile:
            return Damage(path, f"not a regular file but {_node_kind(os.stat(path).st_mode)}")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            return Damage(path, f"unreadable ({type(error).__name__}: {error})")
        return self._check(path, record)

    def _check(self, path: Path, record: Any) -> Damage | None:
        if not isinstance(record, dict):
            return Damage(path, f"not a JSON object but {type(record).__name__}")
        missing = [key for key in COMMON_FIELDS if key not in record]
        if missing:
            return Damage(path, f"missing fields {missing}")
        if record["schema"] != SCHEMA:
            return Damage(path, f"schema {record['schema']!r}, expected {SCHEMA}")
        if record["checksum"] != sha256(_canonical(record)):
            return Damage(path, "checksum mismatch (edited or partly written)")
        if record["run_id"] != path.stem:
            return Damage(path, f"holds run {record['run_id']!r}")
        missing = [key for key in self.required.get(record["kind"], ()) if key not in record]
        if missing:
            return Damage(path, f"missing fields {missing} of kind {record['kind']!r}")
        artifacts = record.get("artifacts", {})
        for field, listed in (("files", record["files"]), ("artifacts", artifacts)):
            if not isinstance(listed, dict):
                return Damage(path, f"its {field} are not a mapping but {type(listed).__name__}")
            try:
                for relative in listed:
                    inside(self.root, relative)
            except ValueError as error:
                return Damage(path, f"its {field} name {error}: refused, nothing outside {self.root} is read")
        for relative, digest in record["files"].items():
            damage = self._check_file(path, self.root / relative, digest, "file", required=True)
            if damage is not None:
                return damage
        for relative, digest in artifacts.items():
            damage = self._check_file(path, self.root / relative, digest, "artifact", required=False)
            if damage is not None:
                return damage
        check = self.checks.get(record["kind"])
        reason = check(record, self.root) if check is not None else None
        return None if reason is None else Damage(path, f"inconsistent: {reason}")

    @staticmethod
    def _check_file(path: Path, file: Path, digest: str, what: str, required: bool) -> Damage | None:
        """The damage of a record whose listed ``file`` is absent (when ``required``), unreadable or changed."""
        try:
            content = read_regular(file)
        except FileNotFoundError:
            return Damage(path, f"its {what} {file} is missing") if required else None
        except OSError as error:
            return Damage(path, f"its {what} {file} cannot be read ({error})")
        if sha256(content) != digest:
            return Damage(path, f"its {what} {file} does not match its checksum")
        return None

    def is_done(self, run_id: str) -> bool:
        """Whether ``run_id`` has a record that verifies."""
        return self.verify(run_id) is None

    def quarantine(self, damage: Damage) -> Path:
        """Move a damaged record aside to ``<name>.damaged`` (kept for inspection); return the new path."""
        target = damage.path.with_name(damage.path.name + ".damaged")
        os.replace(damage.path, target)
        return target

    def save(self, record: dict[str, Any], files: dict[str, bytes]) -> None:
        """Write ``files`` (relative to the root), then the record, which marks the run finished."""
        for relative, content in files.items():
            atomic_write_bytes(inside(self.root, relative), content)
        text = json.dumps(record, indent=1, sort_keys=True, default=jsonable)
        atomic_write_text(self.path(record["run_id"]), text)

    def load(self, run_id: str) -> dict[str, Any]:
        """The record of ``run_id`` (verified).

        :raises ValueError: naming the file, if the record is missing or damaged
        """
        damage = self.verify(run_id)
        if damage is not None:
            raise ValueError(f"run record {damage}")
        data: dict[str, Any] = json.loads(read_regular(self.path(run_id)).decode("utf-8"))
        return data

    def artifact(self, record: dict[str, Any], suffix: str) -> Path | None:
        """The file of ``record`` (required or artifact) whose path ends with ``suffix``; None if it lists none.

        :raises FileNotFoundError: naming the file and the run, if the record lists it but it is absent
        """
        listed = [*record["files"], *record.get("artifacts", {})]
        matches = [relative for relative in listed if relative.endswith(suffix)]
        if not matches:
            return None
        file = inside(self.root, matches[0])
        if not file.is_file():
            raise FileNotFoundError(
                f"{file} (of finished run {record['run_id']}) is not in this checkout: large artifacts are kept "
                f"out of git; remove {self.path(record['run_id'])} and rerun the grid to make it again"
            )
        return file

    def run_ids(self) -> list[str]:
        """The ids of every record file (verified or not), sorted."""
        return sorted(path.stem for path in self.records_dir.glob("*.json"))

    def records(self) -> list[dict[str, Any]]:
        """Every record that verifies, ordered by run id."""
        return [self.load(run_id) for run_id in self.run_ids() if self.is_done(run_id)]


#: The kind of a compare record, and the result fields it must have to be reused.
COMPARE_RECORD_KIND = "compare-run"
COMPARE_RECORD_FIELDS: tuple[str, ...] = (
    "policy_class",
    "curve",
    "best_timestep",
    "best_eval_mean",
    "test_mean_reward",
    "episodes",
    "train_seconds",
)


def close(a: Any, b: Any) -> bool:
    """Whether two recorded numbers agree (up to the rounding of a sum taken in another order)."""
    return isinstance(a, int | float) and isinstance(b, int | float) and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)


def _first(items: Iterable[str]) -> str | None:
    return next(iter(items), None)


def compare_consistency(record: dict[str, Any], root: Path) -> str | None:
    """What in a ``compare`` record disagrees: each episode's step reward with its reward and length, the test
    mean with the episodes, the best checkpoint with the curve, test episode 0 with its traced rewards, and the
    curve with the run's ``evaluations.npz`` (where the record lists one)."""
    episodes, curve = record["episodes"], record["curve"]
    if not isinstance(episodes, list) or not episodes or not all(isinstance(e, dict) for e in episodes):
        return "its episodes are not a non-empty list of episodes"
    try:
        rewards = [e["reward"] for e in episodes]
        bad = _first(
            f"episode {i}'s step_reward {e['step_reward']!r} is not its reward / length"
            for i, e in enumerate(episodes)
            if not close(e["step_reward"], e["reward"] / max(e["length"], 1))
        )
        if bad:
            return bad
        if not close(record["test_mean_reward"], float(np.mean(rewards))):
            return f"test_mean_reward {record['test_mean_reward']!r} is not the mean of its episodes' rewards"
        if curve and not close(record["best_eval_mean"], max(point["mean"] for point in curve)):
            return f"best_eval_mean {record['best_eval_mean']!r} is not the best mean of its curve"
        traced = [e for e in episodes if e.get("trial") == 0 and e.get("episode") == 0]
    except (KeyError, TypeError, ValueError) as error:
        return f"its episodes or curve lack a number ({type(error).__name__}: {error})"
    return _trace_disagrees(record, root, traced) or _evaluations_disagree(record, root)


def _trace_disagrees(record: dict[str, Any], root: Path, traced: list[dict[str, Any]]) -> str | None:
    """What in test episode 0 disagrees with the run's trace (None when it lists no trace)."""
    trace = _first(relative for relative in record["files"] if relative.endswith("trace.npz"))
    if trace is None or not traced:
        return None
    try:
        with np.load(io.BytesIO(read_regular(root / trace)), allow_pickle=False) as data:
            steps = data["rewards"] if "rewards" in data.files else None
    except (OSError, ValueError, KeyError) as error:
        return f"its trace {trace} cannot be read ({type(error).__name__})"
    if steps is None:
        return None
    if len(steps) != traced[0]["length"] or not close(traced[0]["reward"], float(np.sum(steps))):
        return (
            f"test episode 0 (reward {traced[0]['reward']!r}, {traced[0]['length']} steps) is not its trace "
            f"{trace} ({float(np.sum(steps))!r} over {len(steps)} steps)"
        )
    return None


def _evaluations_disagree(record: dict[str, Any], root: Path) -> str | None:
    """What in the curve disagrees with the run's ``evaluations.npz`` (None when it lists none: older records)."""
    name = _first(relative for relative in record["files"] if relative.endswith("/evaluations.npz"))
    if name is None:
        return None
    try:
        with np.load(io.BytesIO(read_regular(root / name)), allow_pickle=False) as data:
            timesteps, results, lengths = data["timesteps"], data["results"], data["ep_lengths"]
    except (OSError, ValueError, KeyError) as error:
        return f"its evaluations {name} cannot be read ({type(error).__name__})"
    try:
        curve = [(point["timestep"], point["mean"]) for point in record["curve"]]
    except (KeyError, TypeError) as error:
        return f"its curve lacks a number ({type(error).__name__}: {error})"
    if results.ndim != 2 or lengths.shape != results.shape or timesteps.tolist() != [step for step, _ in curve]:
        return f"its evaluations {name} are not at the steps of its curve"
    means = results.mean(axis=1)
    bad = _first(str(step) for (step, mean), row in zip(curve, means, strict=True) if not close(mean, float(row)))
    return None if bad is None else f"its curve's mean at step {bad} is not that of {name}"


def open_compare_store(out_dir: Path) -> RunStore:
    """The finished runs of a ``compare`` output folder (``adapt --models-from`` reads them too)."""
    return RunStore(out_dir, {COMPARE_RECORD_KIND: COMPARE_RECORD_FIELDS}, {COMPARE_RECORD_KIND: compare_consistency})


def _maker(root: Path) -> tuple[str, str] | None:
    """The command that made the folder ``root`` and the file that says so, judged by its first readable record
    (a kind is named after its command: ``compare-run``, ``adapt-cell``) or by ``adapt``'s ``config.json``."""
    for path in sorted((root / "records").glob("*.json")):
        try:
            kind = json.loads(read_regular(path).decode("utf-8")).get("kind")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            continue
        if isinstance(kind, str) and kind:
            return kind.split("-", 1)[0], f"{path.name} is a record of kind {kind!r}"
    try:
        config = json.loads(read_regular(root / "config.json").decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if isinstance(config, dict) and {"response", "adapt_steps"} <= set(config):
        return "adapt", "its config.json is adapt's"
    return None


def check_folder_of(root: Path, command: str, option: str = "--out") -> None:
    """Check that the folder ``root`` is new or was made by ``command``, so that two commands never write into
    each other's records.

    :raises ValueError: naming ``option``, the folder and the command that made it
    """
    made = _maker(Path(root))
    if made is not None and made[0] != command:
        raise ValueError(
            f"{option} {str(root)!r} was made by sb3-paramact {made[0]} ({made[1]}), not by {command}: give "
            f"another folder"
        )
