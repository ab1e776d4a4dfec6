"""``compare --backend ray --ray-address`` against a real local Ray cluster: a worker killed mid-run loses nothing
and counts nothing twice; a node that cannot run the package is refused in one line."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from types import SimpleNamespace

import pytest

import sb3_paramact
from sb3_paramact.experiments.common.backends import NODE_PACKAGES, _ray_output, node_refusal, version_probe

#: 2 seeds x 2 variants of 200 steps, tested on 2 episodes of 30 steps (tests/test_compare.py's tiny grid).
GRID = [
    "--seeds", "2",
    "--variants", "param", "classic",
    "--n-timesteps", "200",
    "--trials", "2",
    "--episodes", "1",
    "--max-steps", "30",
    "--eval-freq", "100",
    "--eval-episodes", "1",
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--bootstrap-reps", "100",
]  # fmt: skip
#: The process title of a Ray worker while it runs a run of the grid (Ray names it after the task's function).
TASK_TITLE = "ray::safe_execute"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def processes() -> dict[int, tuple[int, str]]:
    """Every process of this machine: pid -> (parent pid, command line)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
            parent = int((entry / "stat").read_text().rpartition(")")[2].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        found[int(entry.name)] = (parent, command)
    return found


def cluster_pids(marks: tuple[str, ...]) -> set[int]:
    """The processes of the cluster this test started (a command line naming its folder or port) and theirs."""
    every = processes()
    ours = {pid for pid, (_, command) in every.items() if any(mark in f"{command} " for mark in marks)}
    while True:
        more = {pid for pid, (parent, _) in every.items() if parent in ours} - ours
        if not more:
            return ours
        ours |= more


def stop_cluster(marks: tuple[str, ...]) -> None:
    """What ``ray stop`` does, for this cluster's processes only (``ray stop`` ends every Ray of the machine)."""
    pids = cluster_pids(marks)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.time() + 3
        while time.time() < deadline and any(Path(f"/proc/{pid}").exists() for pid in pids):
            time.sleep(0.2)


@dataclass
class Cluster:
    """A local Ray cluster started by a test.

    :param address: Its ``--ray-address``
    :param env: The environment of its drivers (its token)
    :param folder: Its temporary folder
    :param marks: What the command lines of its processes contain (:func:`cluster_pids`)
    """

    address: str
    env: dict[str, str]
    folder: Path
    marks: tuple[str, ...]


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    """A head node on 127.0.0.1 with 2 CPUs and its own token.

    The cluster's own processes see no ``PYTHONPATH`` (Ray still hands each driver's ``sys.path`` to the
    workers on the driver's machine).
    """
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install -e '.[ray]')")
    if not Path("/proc/self/cmdline").exists():
        pytest.skip("finding the cluster's processes reads /proc (Linux)")
    folder = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
    token = folder / "token"
    token.write_text(secrets.token_hex(32))
    port = free_port()
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"}
    env.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    cluster_env = {key: value for key, value in env.items() if key != "PYTHONPATH"}
    # Its folder, or its port after any address (Ray's client server names the node's own address, not 127.0.0.1).
    marks = (str(folder), f":{port} ")
    ray_cli = [sys.executable, "-m", "ray.scripts.scripts"]
    start = [*ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port), "--num-cpus", "2"]
    start += ["--include-dashboard", "false", "--temp-dir", str(folder / "t"), "--disable-usage-stats"]
    try:
        started = subprocess.run(start, env=cluster_env, cwd=folder, capture_output=True, text=True, timeout=120)
        assert started.returncode == 0, started.stdout + started.stderr
        yield Cluster(f"127.0.0.1:{port}", env, folder, marks)
    finally:
        stop_cluster(marks)
        shutil.rmtree(folder, ignore_errors=True)


def titled(title: str, pids: set[int]) -> list[int]:
    return [pid for pid in pids if processes().get(pid, (0, ""))[1].startswith(title)]


def test_a_grid_survives_a_killed_worker_and_counts_each_run_once(cluster: Cluster, tmp_path: Path) -> None:
    address, env = cluster.address, cluster.env
    out = tmp_path / "out"
    command = [sys.executable, "-m", "sb3_paramact.experiments.compare", *GRID, "--out", str(out)]
    command += ["--backend", "ray", "--ray-address", address]
    log = tmp_path / "stderr.txt"
    with log.open("w") as sink:  # a file, not a pipe: the progress lines never block the driver
        driver = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=sink)
    killed, most_claims = None, 0
    try:
        # Killing a worker at a chosen step cannot be timed from outside: kill one that is running a run once the
        # first record is written, while the other runs are in flight.
        deadline = time.time() + 150
        while time.time() < deadline and driver.poll() is None:
            most_claims = max(most_claims, len(list((out / "claims").glob("*.lock"))))
            if killed is not None:
                time.sleep(0.1)
                continue
            if list((out / "records").glob("*.json")) if (out / "records").is_dir() else []:
                running = titled(TASK_TITLE, cluster_pids(cluster.marks))
                if running:
                    killed = running[0]
                    os.kill(killed, signal.SIGKILL)
            time.sleep(0.1)
        driver.wait(timeout=150)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    stderr = log.read_text()
    assert killed is not None, f"no worker was running a run after the first record:\n{stderr}"
    assert driver.returncode == 0, stderr
    assert 1 <= most_claims <= 2, "the driver claims more runs than the cluster's 2 CPUs start"
    package = Path(sb3_paramact.__file__).resolve().parent  # the folder the driver ships
    assert f"Ray: 1 nodes run sb3-paramact {sb3_paramact.__version__} from {package}" in stderr

    records = [json.loads(path.read_text()) for path in sorted((out / "records").glob("*.json"))]
    run_ids = [record["run_id"] for record in records]
    assert len(run_ids) == 4 and len(set(run_ids)) == 4
    reported = [json.loads(line)["run_id"] for line in (out / "runs.jsonl").read_text().splitlines()]
    assert sorted(reported) == sorted(run_ids)
    assert "[compare] 4 runs finished, 0 reused, 0 failed; report:" in stderr, stderr
    summary = json.loads((out / "summary.json").read_text())["Pendulum-v1"]
    assert {variant: len(stats["seed_scores"]) for variant, stats in summary["variants"].items()} == {
        "param": 2,
        "classic": 2,
    }
    assert not list((out / "errors").glob("*")) if (out / "errors").is_dir() else True


PROBE = """
import json, shutil, sys, ray
from sb3_paramact.experiments.common.backends import ray_runtime_env, version_probe
ray.init(address=sys.argv[1], runtime_env=ray_runtime_env(), log_to_driver=False)
shutil.rmtree(sys.argv[2])  # uploaded: from now on the cluster has the package only from its runtime_env
print(json.dumps(ray.get(ray.remote(num_cpus=0)(version_probe()).remote())))
"""


def test_the_nodes_import_the_package_the_driver_ships(cluster: Cluster, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(Path(sb3_paramact.__file__).parent, copy / "sb3_paramact")
    env = {**cluster.env, "PYTHONPATH": str(copy)}  # Ray hands the driver's sys.path to workers on its machine
    probe = subprocess.run(
        [sys.executable, "-c", PROBE, cluster.address, str(copy)],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert probe.returncode == 0, probe.stderr
    report = json.loads(probe.stdout.strip().splitlines()[-1])
    assert report["sb3-paramact-file"].startswith(str(cluster.folder / "t")), report
    assert report["sb3-paramact"] == sb3_paramact.__version__


def test_a_node_without_the_packages_dependencies_is_refused_in_one_line() -> None:
    pytest.importorskip("ray")  # the probe is a Ray task
    driver = version_probe()()
    lacking = {"node": "10.0.0.7", "python": driver["python"], "error": "cannot import sb3_paramact (No module...)"}
    assert node_refusal(driver, [driver, lacking]) == (
        "Ray node 10.0.0.7 cannot import sb3_paramact (No module...); install the package's dependencies there "
        "(pip install -e '.[ray]')"
    )
    other = {**driver, "node": "10.0.0.8", NODE_PACKAGES[0]: "1.0.0"}
    assert node_refusal(driver, [other]) == (
        f"Ray node 10.0.0.8 has {NODE_PACKAGES[0]} 1.0.0, this driver {driver[NODE_PACKAGES[0]]}; install the same "
        "version on every node"
    )
    assert node_refusal(driver, [{**driver, "node": "10.0.0.9", "sb3-paramact-file": "/elsewhere"}]) is None


def test_a_run_whose_ray_task_is_lost_fails_alone() -> None:
    ray = pytest.importorskip("ray")

    class Lost:
        def get(self, ref: object) -> None:
            raise ray.exceptions.WorkerCrashedError()

    output = _ray_output(Lost(), object(), SimpleNamespace(run_id="Pendulum-v1__ddpg__param__seed0__0"))
    assert output.run_id == "Pendulum-v1__ddpg__param__seed0__0" and output.record is None
    assert output.error is not None and output.error.startswith("WorkerCrashedError: ")


def test_the_first_task_reports_a_node_where_the_package_does_not_import(tmp_path: Path) -> None:
    cloudpickle = pytest.importorskip("ray.cloudpickle")
    (tmp_path / "probe.pkl").write_bytes(cloudpickle.dumps(version_probe()))
    node = "import sys, json, ray.cloudpickle as c; sys.modules['sb3_paramact'] = None; "
    node += "print(json.dumps(c.loads(open('probe.pkl', 'rb').read())()))"
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    ran = subprocess.run([sys.executable, "-c", node], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert ran.returncode == 0, ran.stderr
    report = json.loads(ran.stdout)
    refusal = node_refusal(version_probe()(), [report])
    assert refusal == (
        f"Ray node {report['node']} cannot import sb3_paramact (ModuleNotFoundError: import of sb3_paramact halted; "
        "None in sys.modules); install the package's dependencies there (pip install -e '.[ray]')"
    )


OTHER_SB3 = """
import os, sys
from sb3_paramact.experiments.common import backends
from sb3_paramact.experiments.compare.command import main

real, driver = backends.version_probe, os.getpid()


def other_sb3():
    probe = real()

    def versions():
        report = probe()
        if os.getpid() != driver:  # on the node only
            report["stable-baselines3"] = "0.0.1"
        return report

    return versions


backends.version_probe = other_sb3
sys.exit(main(sys.argv[1:]))
"""


def test_compare_refuses_a_node_with_another_stable_baselines3_in_one_line(cluster: Cluster, tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = [*GRID, "--out", str(out), "--backend", "ray", "--ray-address", cluster.address]
    ran = subprocess.run(
        [sys.executable, "-c", OTHER_SB3, *argv], env=cluster.env, capture_output=True, text=True, timeout=150
    )
    assert ran.returncode == 2, ran.stderr
    last = ran.stderr.strip().splitlines()[-1]
    assert last.startswith("sb3-paramact compare: error: Ray node "), ran.stderr
    assert last.endswith(
        f" has stable-baselines3 0.0.1, this driver {metadata.version('stable-baselines3')}; install the same version "
        "on every node"
    )
    assert not list(out.rglob("*.json")), "a refused cluster trained something"
