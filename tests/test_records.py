"""Run records: checksums, damage detection by path, quarantine, and permissions that honour the umask."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from sb3_paramact.common.atomic import atomic_write_text
from sb3_paramact.experiments.common.records import RunStore, make_record, sha256

REQUIRED = {"demo": ("score",)}


def _store_with_one(tmp_path: Path) -> tuple[RunStore, dict[str, object]]:
    store = RunStore(tmp_path, REQUIRED)
    files = {"runs/r1/model.bin": b"weights"}
    record = make_record("demo", "r1", {"seed": 1}, {"score": 2.5}, files, {"torch": "x"}, {"cpu": "y"})
    store.save(record, files)
    return store, record


def test_a_saved_record_verifies_and_loads(tmp_path: Path) -> None:
    store, record = _store_with_one(tmp_path)
    assert store.verify("r1") is None and store.is_done("r1")
    assert store.load("r1") == record
    assert [r["run_id"] for r in store.records()] == ["r1"]


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (lambda p: p.write_text(p.read_text()[:40]), "unreadable"),
        (lambda p: p.write_text("{}"), "missing fields"),
        (lambda p: p.write_text("[1, 2]"), "not a JSON object"),
        (lambda p: p.write_text(p.read_text().replace("2.5", "3.5")), "checksum mismatch"),
        (lambda p: (p.parent.parent / "runs/r1/model.bin").unlink(), "is missing"),
        (lambda p: (p.parent.parent / "runs/r1/model.bin").write_bytes(b"other"), "does not match"),
    ],
)
def test_damage_is_named_by_path_and_the_run_is_not_done(tmp_path: Path, damage, reason: str) -> None:  # type: ignore[no-untyped-def]
    store, _ = _store_with_one(tmp_path)
    damage(store.path("r1"))
    found = store.verify("r1")
    assert found is not None and reason in found.reason and found.path == store.path("r1")
    assert not store.is_done("r1")
    with pytest.raises(ValueError, match=str(store.path("r1"))):
        store.load("r1")
    assert store.records() == []
    moved = store.quarantine(found)
    assert moved.name == "r1.json.damaged" and moved.is_file() and not store.path("r1").exists()


def test_a_record_of_another_schema_is_damaged(tmp_path: Path) -> None:
    store, record = _store_with_one(tmp_path)
    store.path("r1").write_text(json.dumps({**record, "schema": 0}))
    found = store.verify("r1")
    assert found is not None and "schema" in found.reason


def test_a_record_without_its_kinds_fields_is_damaged(tmp_path: Path) -> None:
    store = RunStore(tmp_path, REQUIRED)
    record = make_record("demo", "r2", {}, {"other": 1}, {}, {}, {})
    store.save(record, {})
    found = store.verify("r2")
    assert found is not None and "['score']" in found.reason


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_files_honour_the_umask(tmp_path: Path, mask: int) -> None:
    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "f.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f.txt").stat().st_mode) == 0o666 & ~mask


def test_an_artifact_may_be_absent_but_not_different(tmp_path: Path) -> None:
    store = RunStore(tmp_path, REQUIRED)
    files, artifacts = {"runs/r1/trace.npz": b"trace"}, {"runs/r1/model.zip": b"weights"}
    record = make_record("demo", "r1", {}, {"score": 1.0}, files, {}, {}, artifacts)
    store.save(record, {**files, **artifacts})
    assert record["artifacts"] == {"runs/r1/model.zip": sha256(b"weights")} and store.is_done("r1")
    assert store.artifact(record, "model.zip") == tmp_path / "runs/r1/model.zip"
    assert store.artifact(record, "trace.npz") == tmp_path / "runs/r1/trace.npz"
    assert store.artifact(record, "other.bin") is None
    (tmp_path / "runs/r1/model.zip").write_bytes(b"changed")
    found = store.verify("r1")
    assert found is not None and "artifact" in found.reason and "model.zip does not match" in found.reason
    (tmp_path / "runs/r1/model.zip").unlink()
    assert store.is_done("r1")
    with pytest.raises(FileNotFoundError, match=r"model\.zip \(of finished run r1\) is not in this checkout"):
        store.artifact(record, "model.zip")


def test_a_file_cannot_be_both_required_and_an_artifact() -> None:
    with pytest.raises(ValueError, match="both as files and as artifacts"):
        make_record("demo", "r1", {}, {}, {"a": b"1"}, {}, {}, {"a": b"1"})


def test_records_name_the_commit_of_the_checkout_that_made_them(tmp_path: Path) -> None:
    import shutil
    import subprocess
    import sys

    from sb3_paramact.experiments.common.machine import library_versions, source_commit

    repo = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("not run from a git checkout")
    assert source_commit().removesuffix("+dirty") == head.stdout.strip()
    assert library_versions()["sb3-paramact-commit"] == source_commit()
    # The same package outside any checkout (as from a wheel) says so instead of naming a commit.
    shutil.copytree(repo / "sb3_paramact", tmp_path / "sb3_paramact")
    code = "from sb3_paramact.experiments.common.machine import source_commit; print(source_commit())"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "not a git checkout"
