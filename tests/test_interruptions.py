"""Kills, full disks and a second process on the same folder: nothing is left running, half-written or done twice."""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from sb3_paramact.cli import main as cli_main
from sb3_paramact.experiments.common import scratch
from sb3_paramact.experiments.common.locks import try_lock
from sb3_paramact.experiments.common.records import open_compare_store as open_store
from sb3_paramact.experiments.compare.command import main as compare_main

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

TINY = [
    "--seeds", "2",
    "--trials", "1",
    "--episodes", "1",
    "--max-steps", "40",
    "--eval-episodes", "1",
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--bootstrap-reps", "100",
]  # fmt: skip


def compare_command(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_paramact", "compare", *TINY, *args, "--out", str(out)]


def environment(tmp: Path) -> dict[str, str]:
    """The subprocess's environment: its own temporary folder, so that its run folders can be counted."""
    tmp.mkdir(parents=True, exist_ok=True)
    return {**os.environ, "TMPDIR": str(tmp), "OMP_NUM_THREADS": "1"}


def children(pid: int) -> list[int]:
    """The live (not zombie) child processes of ``pid``."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def wait_for(condition, seconds: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {seconds} s waiting for {what}")
        time.sleep(0.2)


def free(lock_file: Path) -> bool:
    lock = try_lock(lock_file)
    if lock is not None:
        lock.release(remove=False)
    return lock is not None


def run_folders(tmp: Path) -> list[Path]:
    return sorted(tmp.glob(scratch.PREFIX + "*")) + sorted(tmp.glob("." + scratch.PREFIX + "*"))


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM])
def test_a_stopped_driver_leaves_no_worker_and_no_run_folder(signum: int, tmp_path: Path) -> None:
    tmp, out = tmp_path / "tmp", tmp_path / "out"
    command = compare_command(out, "--n-timesteps", "20000", "--eval-freq", "10000", "--workers", "2")
    driver = subprocess.Popen(command, env=environment(tmp), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        # Both workers are inside a run once each has its run folder.
        wait_for(lambda: len(run_folders(tmp)) == 2 or driver.poll() is not None, 240, "two runs to start")
        assert driver.poll() is None, driver.communicate()
        workers = children(driver.pid)
        assert len(workers) >= 2
        driver.send_signal(signum)
        _, stderr = driver.communicate(timeout=60)
        wait_for(lambda: not any(alive(pid) for pid in workers), 30, f"workers {workers} to end")
    finally:
        for pid in [driver.pid, *workers]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        driver.wait()
    assert not run_folders(tmp), "a run's temporary folder was left behind"
    assert all(free(claim) for claim in (out / "claims").glob("*.lock")), "a claim outlived its process"
    if signum == signal.SIGTERM:
        assert driver.returncode == 128 + signum
        assert "Traceback" not in stderr
        assert "interrupted (SIGTERM): finished runs kept; rerun to resume" in stderr.splitlines()[-1]


def test_a_killed_run_s_folder_is_swept_by_the_next_grid(tmp_path: Path) -> None:
    tmp = tmp_path / "tmp"
    holder = "from sb3_paramact.experiments.common.scratch import scratch_folder as f\nimport time\n"
    holder += "with f() as p:\n    print(p, flush=True)\n    time.sleep(600)\n"
    dead = subprocess.Popen([sys.executable, "-c", holder], env=environment(tmp), stdout=subprocess.PIPE, text=True)
    live = subprocess.Popen([sys.executable, "-c", holder], env=environment(tmp), stdout=subprocess.PIPE, text=True)
    try:
        assert dead.stdout is not None and live.stdout is not None
        dead_folder, live_folder = Path(dead.stdout.readline().strip()), Path(live.stdout.readline().strip())
        dead.kill()
        dead.wait()
        assert dead_folder.is_dir()
        assert scratch.sweep(tmp) == [dead_folder]
        assert not dead_folder.exists() and live_folder.is_dir()
    finally:
        live.kill()
        live.wait()
        dead.kill()
        dead.wait()
    assert scratch.sweep(tmp) == [live_folder]


def test_two_processes_on_one_folder_split_its_grid(tmp_path: Path) -> None:
    out = tmp_path / "out"
    command = compare_command(out, "--n-timesteps", "300", "--eval-freq", "150", "--workers", "1")
    env = environment(tmp_path / "tmp")
    first = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    second = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    errors = [process.communicate(timeout=600)[1] for process in (first, second)]
    assert first.returncode == 0 and second.returncode == 0, errors
    # Every run trained exactly once: one TensorBoard event file per run, four finished lines in all.
    event_files = sorted((out / "tb").rglob("events.out.tfevents.*"))
    assert len({path.parent for path in event_files}) == 4
    assert len(event_files) == 4, [str(p.relative_to(out)) for p in event_files]
    finished = [line for text in errors for line in text.splitlines() if "] finished " in line]
    assert len(finished) == 4, errors
    # Each process waited for the other's runs, so both reports hold the whole grid.
    assert "finished runs: 4 of 4" in (out / "report.md").read_text()
    assert not list((out / "claims").glob("*.lock"))


FULL_DISK = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, as on a full disk
limit = int(sys.argv.pop(1))
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
from sb3_paramact.cli import main
sys.exit(main(sys.argv[1:]))
"""


def run_on_full_disk(limit: int, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``sb3-paramact ARGS`` where no file may grow past ``limit`` bytes."""
    command = [sys.executable, "-c", FULL_DISK, str(limit), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)


@pytest.fixture(scope="module")
def small_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from stable_baselines3 import TD3

    from sb3_paramact import ParamTanhPolicy

    path = tmp_path_factory.mktemp("model") / "model.zip"
    TD3(ParamTanhPolicy, "Pendulum-v1", policy_kwargs={"net_arch": [8]}, seed=0).save(path)
    return path


@pytest.mark.parametrize("file_format, name", [("onnx", "actor.onnx"), ("torchscript", "actor.pt")])
def test_an_export_that_cannot_be_written_keeps_the_old_file(
    file_format: str, name: str, small_model: Path, tmp_path: Path
) -> None:
    target = tmp_path / name
    export = ["export", str(small_model), "--format", file_format, "--out", str(target)]
    assert cli_main(export) == 0
    good = target.read_bytes()
    failed = run_on_full_disk(len(good) // 2, *export)
    assert failed.returncode == 1, failed.stderr
    assert failed.stderr.count("\n") == 1 and "Traceback" not in failed.stderr, failed.stderr
    assert f"cannot write {target}" in failed.stderr and "the existing file is kept" in failed.stderr
    assert target.read_bytes() == good
    assert sorted(path.name for path in tmp_path.iterdir()) == [name], "a temporary file was left behind"


def full_disk(monkeypatch: pytest.MonkeyPatch, full: Callable[[Path], bool]) -> None:
    """Make the disk full for the files ``full(path)`` picks: their temporary file writes to ``/dev/full``."""
    real = tempfile.mkstemp

    def mkstemp(*args: Any, **kwargs: Any) -> tuple[int, str]:
        fd, name = real(*args, **kwargs)
        if full(Path(name)):
            os.close(fd)
            fd = os.open("/dev/full", os.O_WRONLY)
        return fd, name

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


def last_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return err.strip().splitlines()[-1]


ADAPT_QUICK = ["--preset", "quick", "--gain", "0.5"]
ONE_RUN = [*TINY, "--variants", "param", "--n-timesteps", "300", "--eval-freq", "150", "--workers", "1"]


@pytest.fixture(scope="module")
def one_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("grid") / "out"
    assert compare_main([*ONE_RUN, "--seeds", "0,", "--out", str(out)]) == 0
    return out


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_disk_stops_compare_in_one_line_and_keeps_finished_runs(
    one_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(one_run, out)
    capsys.readouterr()
    full_disk(monkeypatch, lambda path: path.is_relative_to(out / "runs"))
    assert compare_main([*ONE_RUN, "--seeds", "0,1", "--out", str(out)]) == 1
    line = last_line(capsys)
    assert line.startswith(f"[compare] cannot write {out / 'runs'}/") and "No space left on device" in line
    assert line.endswith("finished runs kept; rerun to resume")
    store = open_store(out)
    assert [store.is_done(run_id) for run_id in sorted(store.run_ids())] == [True]  # the finished run, kept
    assert not list(out.rglob("*.tmp")) and all(free(claim) for claim in (out / "claims").glob("*.lock"))


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_report_dir_is_named_in_one_line(
    one_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    report_dir = tmp_path / "report"
    full_disk(monkeypatch, lambda path: path.name.startswith(".report.md."))
    args = [*ONE_RUN, "--seeds", "0,", "--out", str(one_run), "--report-only", "--report-dir", str(report_dir)]
    assert compare_main(args) == 1
    line = last_line(capsys)
    assert line == (
        f"[compare] cannot write {report_dir / 'report.md'}: No space left on device; "
        "finished runs kept; rerun to resume"
    )
    assert not list(report_dir.rglob("*.tmp"))


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_disk_stops_adapt_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_paramact.experiments.adapt.command import main as adapt_main

    out = tmp_path / "out"
    full_disk(monkeypatch, lambda path: path.name.startswith(".summary.md."))
    args = [*ADAPT_QUICK, "--variants", "param", "--seeds", "1", "--workers", "1"]
    assert adapt_main([*args, "--out", str(out)]) == 1
    line = last_line(capsys)
    assert (
        line
        == f"[adapt] cannot write {out / 'summary.md'}: No space left on device; finished runs kept; rerun to resume"
    )
    assert not list(out.rglob("*.tmp"))


def fake_ray(monkeypatch: pytest.MonkeyPatch, error: Exception) -> None:
    """Install a ``ray`` whose ``init`` raises ``error`` (the real one is not needed to reach the message)."""
    ray, util, ray_queue = (types.ModuleType(name) for name in ("ray", "ray.util", "ray.util.queue"))

    def init(**kwargs: Any) -> None:
        raise error

    ray.init, ray.is_initialized, ray.shutdown = init, lambda: False, lambda: None  # type: ignore[attr-defined]
    ray_queue.Queue = object  # type: ignore[attr-defined]
    ray.util, util.queue = util, ray_queue  # type: ignore[attr-defined]
    for name, module in (("ray", ray), ("ray.util", util), ("ray.util.queue", ray_queue)):
        monkeypatch.setitem(sys.modules, name, module)


def closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.mark.parametrize("command", ["compare", "adapt"])
def test_a_ray_address_where_nothing_listens_is_refused_in_one_line(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_paramact.experiments.adapt.command import main as adapt_main

    fake_ray(monkeypatch, ConnectionError("no cluster"))
    address = f"127.0.0.1:{closed_port()}"
    args = ["--variants", "param", "--seeds", "1", "--backend", "ray", "--ray-address", address]
    main, extra = (
        (compare_main, ONE_RUN) if command == "compare" else (adapt_main, ["--preset", "quick", "--gain", "0.5"])
    )
    with pytest.raises(SystemExit) as stop:
        main([*extra, *args, "--out", str(tmp_path / "out")])
    assert stop.value.code == 2
    line = last_line(capsys)
    assert f"error: --ray-address {address}: no Ray cluster answers there" in line
    assert not (tmp_path / "out" / "records").exists(), "something ran before the address was checked"


def test_a_ray_that_does_not_start_is_told_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    fake_ray(monkeypatch, ConnectionError("Could not find any running Ray instance.\nPlease start one."))
    args = [*ONE_RUN, "--seeds", "1", "--backend", "ray", "--ray-address", "auto", "--out", str(tmp_path / "out")]
    assert compare_main(args) == 2
    line = last_line(capsys)
    assert line == (
        "sb3-paramact compare: error: --ray-address auto: Ray did not start "
        "(ConnectionError: Could not find any running Ray instance.)"
    )


def test_adapt_without_ray_says_how_to_install_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_paramact.experiments.adapt.command import main as adapt_main

    if importlib.util.find_spec("ray") is not None:
        pytest.skip("ray is installed")
    with pytest.raises(SystemExit) as stop:
        adapt_main([*ADAPT_QUICK, "--backend", "ray", "--out", str(tmp_path / "out")])
    assert stop.value.code == 2
    assert "pip install 'sb3-paramact[ray]'" in last_line(capsys)
