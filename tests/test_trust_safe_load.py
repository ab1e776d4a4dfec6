"""``safe_load`` of hostile files: size limits checked before anything is inflated or allocated, values checked.

The zip bombs are built for real: a member of zeros deflated one MiB block at a time, so that a file of a
megabyte declares a gibibyte. Where the unchanged loader would have inflated or allocated gigabytes, a
marker stops the test instead (``ReadTooMuch``), so that a loader that gets past the point where it should
have refused fails fast without exhausting the machine.
"""

from __future__ import annotations

import functools
import io
import json
import math
import struct
import subprocess
import sys
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch as th
from stable_baselines3 import SAC, TD3
from torch import nn

import sb3_paramact  # noqa: F401  (registers the package's policy names)
from sb3_paramact.common.safe_load import file_algorithms, safe_load

MIB = 2**20
GIB = 2**30


class ReadTooMuch(BaseException):
    """Raised where the loader inflates or allocates what it should have refused (not an ``Exception``: nothing
    swallows it)."""


@functools.cache
def zeros_crc(size: int) -> int:
    crc, block = 0, bytes(MIB)
    for _ in range(size // MIB):
        crc = zlib.crc32(block, crc)
    return crc


def deflated_zeros(size: int) -> bytes:
    """A raw deflate stream of ``size`` zero bytes (a multiple of 1 MiB), about 1 KB per MiB.

    After a full flush the compressor starts afresh, so every MiB block compresses to the same bytes.
    """
    compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = compressor.compress(bytes(MIB)) + compressor.flush(zlib.Z_FULL_FLUSH)
    return block * (size // MIB) + compressor.flush()


def write_zip(target: Path, members: dict[str, bytes], zeros: dict[str, int] | None = None) -> Path:
    """A zip of ``members`` (stored) and, for each name in ``zeros``, a deflated member of that many zero bytes."""
    entries = [(name, 0, content, len(content), zlib.crc32(content)) for name, content in members.items()]
    entries += [(name, 8, deflated_zeros(size), size, zeros_crc(size)) for name, size in (zeros or {}).items()]
    local, central = b"", b""
    for name, method, content, size, crc in entries:
        encoded = name.encode()
        header = struct.pack(
            "<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, 0x21, crc, len(content), size, len(encoded), 0
        )
        central += struct.pack(
            "<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, method, 0, 0x21, crc, len(content), size, len(encoded),
            0, 0, 0, 0, 0, len(local),
        ) + encoded  # fmt: skip
        local += header + encoded + content
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(entries), len(entries), len(central), len(local), 0)
    target.write_bytes(local + central + end)
    return target


def members_of(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def torch_bytes(payload: object) -> bytes:
    buffer = io.BytesIO()
    th.save(payload, buffer)
    return buffer.getvalue()


def rewritten(
    source: Path, target: Path, edit: Callable[[dict[str, Any]], None] | None = None, **members: bytes
) -> Path:
    """A copy of the SB3 file ``source`` with ``edit`` applied to its data and members (``policy_pth=...``) replaced."""
    contents = members_of(source)
    if edit is not None:
        data = json.loads(contents["data"])
        edit(data)
        contents["data"] = json.dumps(data).encode()
    contents.update({name.replace("_pth", ".pth"): content for name, content in members.items()})
    return write_zip(target, contents)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small TD3 and SAC files, each trained a few steps so that their optimizers have state."""
    folder = tmp_path_factory.mktemp("models")
    files = {}
    for algo in (TD3, SAC):
        model = algo("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, learning_starts=20, batch_size=8)
        model.learn(30)
        files[algo.__name__] = folder / f"{algo.__name__}.zip"
        model.save(files[algo.__name__])
    return files


@pytest.fixture
def no_big_reads(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make reading a zip member that declares over 64 MiB raise :class:`ReadTooMuch`."""
    real_open = zipfile.ZipFile.open

    def guarded(self: zipfile.ZipFile, name: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        info = name if isinstance(name, zipfile.ZipInfo) else self.getinfo(name)
        if mode == "r" and info.file_size > 64 * MIB:
            raise ReadTooMuch(f"inflating {info.filename} ({info.file_size:,} bytes)")
        return real_open(self, name, mode, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "open", guarded)


@pytest.fixture
def no_big_layers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make allocating a ``Linear`` of over 10**8 weights raise :class:`ReadTooMuch` (the meta device is free)."""
    real_init = nn.Linear.__init__

    def guarded(self: nn.Linear, in_features: int, out_features: int, *args: Any, **kwargs: Any) -> None:
        if in_features * out_features > 10**8 and th.get_default_device().type != "meta":
            raise ReadTooMuch(f"allocating a Linear({in_features}, {out_features})")
        real_init(self, in_features, out_features, *args, **kwargs)

    monkeypatch.setattr(nn.Linear, "__init__", guarded)


def refusal(path: Path, algo: type = TD3, **kwargs: Any) -> str:
    """The one-line message of the ``ValueError`` that ``safe_load`` raises for ``path``; it names the file."""
    with pytest.raises(ValueError) as info:
        safe_load(path, algo, "Pendulum-v1", device="cpu", **kwargs)
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message
    return message


# Sizes: the declared sizes and compression ratios are checked before any member is read.


@pytest.mark.parametrize(
    ("member", "limit"),
    [("policy.pth", "max_member_bytes"), ("data", "max_data_bytes"), ("junk.pth", "max_member_bytes")],
)
@pytest.mark.usefixtures("no_big_reads")
def test_a_member_that_declares_a_gibibyte_is_refused_before_it_is_read(
    saved: dict[str, Path], tmp_path: Path, member: str, limit: str
) -> None:
    contents = {name: content for name, content in members_of(saved["TD3"]).items() if name != member}
    bomb = write_zip(tmp_path / "bomb.zip", contents, {member: GIB})
    assert bomb.stat().st_size < 2 * MIB
    message = refusal(bomb)
    assert repr(member) in message and f"declares {GIB:,} bytes, over {limit}=" in message
    assert file_algorithms(bomb, {"td3": TD3}) == []  # what export and adapt call first: it refuses alike


@pytest.mark.usefixtures("no_big_reads")
def test_a_member_over_the_compression_ratio_is_refused(saved: dict[str, Path], tmp_path: Path) -> None:
    contents = {name: content for name, content in members_of(saved["TD3"]).items() if name != "policy.pth"}
    bomb = write_zip(tmp_path / "bomb.zip", contents, {"policy.pth": 100 * MIB})  # under max_member_bytes
    assert "over max_compression_ratio=100" in refusal(bomb)


def test_the_limits_refuse_a_normal_file_when_lowered_and_can_be_raised(saved: dict[str, Path], tmp_path: Path) -> None:
    path = saved["TD3"]
    assert "bytes, over max_member_bytes=1,000" in refusal(path, max_member_bytes=1000)
    assert "'data' declares" in refusal(path, max_data_bytes=1000)
    assert "over max_parameters=100" in refusal(path, max_parameters=100)
    assert "max_buffer_size" in refusal(path, max_buffer_size=1000)
    assert safe_load(path, TD3, "Pendulum-v1", device="cpu").buffer_size == 1_000_000
    contents = {name: content for name, content in members_of(path).items() if name != "pytorch_variables.pth"}
    inflating = write_zip(tmp_path / "inflating.zip", contents, {"pytorch_variables.pth": 2 * MIB})
    assert "over max_compression_ratio" in refusal(inflating)
    raised = refusal(inflating, max_compression_ratio=10_000)  # now read, and refused for what it holds
    assert "pytorch_variables.pth is not a torch file in zip format" in raised


def test_reading_stops_at_the_limit_whatever_the_headers_declare(
    saved: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Headers that lie (here: a check of them switched off) still cannot make a read pass its limit."""
    from sb3_paramact.common import model_zip

    monkeypatch.setattr(model_zip, "check_declared", lambda *args: None)
    contents = {name: content for name, content in members_of(saved["TD3"]).items() if name != "policy.pth"}
    bomb = write_zip(tmp_path / "bomb.zip", contents, {"policy.pth": 8 * MIB})
    assert "its member 'policy.pth' inflates past max_member_bytes=4,194,304 bytes" in refusal(
        bomb, max_member_bytes=4 * MIB
    )


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads the peak RSS from /proc (Linux)")
def test_peak_memory_stays_low_on_zip_bombs(saved: dict[str, Path], tmp_path: Path) -> None:
    """In a fresh process, refusing a 1 GiB ``policy.pth`` and a 1 GiB ``data`` keeps the peak RSS under 1 GB."""
    contents = members_of(saved["TD3"])
    bombs = []
    for member in ("policy.pth", "data"):
        rest = {name: content for name, content in contents.items() if name != member}
        bombs.append(str(write_zip(tmp_path / f"bomb_{member}.zip", rest, {member: GIB})))
    script = (
        "import sys\n"
        "from stable_baselines3 import TD3\n"
        "import sb3_paramact\n"
        "from sb3_paramact.common.safe_load import safe_load\n"
        "for path in sys.argv[1:]:\n"
        "    try:\n"
        "        safe_load(path, TD3, 'Pendulum-v1', device='cpu')\n"
        "        print('loaded')\n"
        "    except ValueError:\n"
        "        print('refused')\n"
        # VmHWM, not ru_maxrss: ru_maxrss survives exec, so it counts the pytest process this one was forked from.
        "print(next(int(line.split()[1]) * 1024 for line in open('/proc/self/status') if line.startswith('VmHWM:')))\n"
    )
    run = subprocess.run([sys.executable, "-c", script, *bombs], capture_output=True, text=True, timeout=300)
    *verdicts, peak = run.stdout.split()
    assert verdicts == ["refused", "refused"], run.stderr[-2000:]
    assert int(peak) < 10**9


@pytest.mark.parametrize(
    ("algo", "policy_kwargs"),
    [
        (TD3, {"net_arch": [60000, 60000]}),  # 14.4 GB of float32 weights in the actor and critics
        (SAC, {"net_arch": {"pi": [8], "qf": [60000, 60000]}}),
        (SAC, {"net_arch": [8], "n_critics": 1000}),
    ],
)
@pytest.mark.usefixtures("no_big_layers")
def test_a_network_too_large_is_refused_before_it_is_built(
    saved: dict[str, Path], tmp_path: Path, algo: type, policy_kwargs: dict[str, Any]
) -> None:
    bad = rewritten(saved[algo.__name__], tmp_path / "bad.zip", lambda data: data.update(policy_kwargs=policy_kwargs))
    message = refusal(bad, algo)
    assert "max_parameters" in message or "policy_kwargs['n_critics'] is 1000" in message


@pytest.mark.usefixtures("no_big_layers")
def test_tqc_quantiles_count_toward_the_parameters(tmp_path: Path) -> None:
    from sb3_contrib import TQC

    TQC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}).save(tmp_path / "tqc.zip")
    more = lambda data: data["policy_kwargs"].update(n_quantiles=2 * 10**7)  # noqa: E731
    bad = rewritten(tmp_path / "tqc.zip", tmp_path / "bad.zip", more)
    assert "over max_parameters=50,000,000" in refusal(bad, TQC)


def test_the_file_buffer_size_is_bounded_and_need_not_be_allocated(saved: dict[str, Path], tmp_path: Path) -> None:
    bad = rewritten(saved["TD3"], tmp_path / "bad.zip", lambda data: data.update(buffer_size=10**12))
    assert "buffer_size is 1000000000000; it must be an integer in [1, 10,000,000] (max_buffer_size" in refusal(bad)
    model = safe_load(bad, TD3, "Pendulum-v1", device="cpu", buffer_size=1)  # for inference: the file's is not read
    assert model.replay_buffer is not None and model.replay_buffer.buffer_size == 1
    huge_batch = rewritten(saved["TD3"], tmp_path / "batch.zip", lambda data: data.update(batch_size=10**12))
    assert "batch_size is 1000000000000" in refusal(huge_batch)


def test_a_replay_buffer_that_does_not_fit_in_memory_is_one_value_error(
    saved: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    from stable_baselines3.common.buffers import ReplayBuffer

    def out_of_memory(*args: Any, **kwargs: Any) -> None:  # what numpy raises for a buffer larger than the machine
        raise MemoryError("Unable to allocate 37.3 TiB for an array")

    monkeypatch.setattr(ReplayBuffer, "__init__", out_of_memory)
    message = refusal(saved["TD3"])
    assert (
        "buffer_size=1,000,000 does not fit in memory; pass a smaller buffer_size (1 to load for inference" in message
    )


# Values: every value the loader takes from the file is checked.


@pytest.mark.parametrize(
    ("algo", "key", "value", "allowed"),
    [
        (TD3, "gamma", "abc", "a finite number in [0, 1]"),
        (TD3, "gamma", math.nan, "a finite number in [0, 1]"),
        (TD3, "gamma", math.inf, "a finite number in [0, 1]"),
        (TD3, "gamma", 1.5, "a finite number in [0, 1]"),
        (TD3, "gamma", None, "a finite number in [0, 1]"),
        (TD3, "learning_rate", -0.001, "a finite number >= 0"),
        (TD3, "learning_rate", "0.001", "a finite number >= 0"),
        (TD3, "tau", [0.005], "a finite number in [0, 1]"),
        (TD3, "batch_size", 0, "an integer in [1, 10,000,000]"),
        (TD3, "batch_size", True, "an integer in [1, 10,000,000]"),
        (TD3, "batch_size", 2.5, "an integer in [1, 10,000,000]"),
        (TD3, "learning_starts", -1, "an integer >= 0"),
        (TD3, "policy_delay", 0, "an integer >= 1"),
        (TD3, "target_policy_noise", -math.inf, "a finite number >= 0"),
        (SAC, "use_sde", 1, "true or false"),
        (SAC, "ent_coef", "abc", "'auto', 'auto_<positive number>' or a finite number >= 0"),
        (SAC, "ent_coef", "auto_-1", "'auto', 'auto_<positive number>' or a finite number >= 0"),
        (SAC, "ent_coef", math.nan, "'auto', 'auto_<positive number>' or a finite number >= 0"),
        (SAC, "target_entropy", "high", "'auto' or a finite number"),
    ],
)
def test_a_setting_of_the_wrong_type_or_range_is_refused(
    saved: dict[str, Path], tmp_path: Path, algo: type, key: str, value: Any, allowed: str
) -> None:
    bad = rewritten(saved[algo.__name__], tmp_path / "bad.zip", lambda data: data.update({key: value}))
    assert f"the file's {key} is {value!r}; it must be {allowed}" in refusal(bad, algo)


def test_a_setting_the_caller_gives_is_not_read_from_the_file(saved: dict[str, Path], tmp_path: Path) -> None:
    bad = rewritten(saved["TD3"], tmp_path / "bad.zip", lambda data: data.update(gamma="abc"))
    assert safe_load(bad, TD3, "Pendulum-v1", device="cpu", gamma=0.9).gamma == 0.9


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"[" * 200_000, "nests deeper than JSON parsing follows"),
        (b'{"gamma": 0.9, "x": "\xff\xfe"}', "is not UTF-8 text"),
        (b'{"gamma": 1' + b"0" * 5000 + b"}", "is not JSON"),
        (b'{"gamma": 0.9', "is not JSON"),
    ],
)
def test_data_that_is_not_json_is_one_value_error(
    saved: dict[str, Path], tmp_path: Path, data: bytes, reason: str
) -> None:
    contents = members_of(saved["TD3"])
    bad = write_zip(tmp_path / "bad.zip", {**contents, "data": data})
    assert reason in refusal(bad)


@pytest.mark.parametrize(
    ("policy_kwargs", "named"),
    [
        ({"net_arch": "abc"}, "policy_kwargs['net_arch'] is 'abc'"),
        ({"net_arch": [8, -1]}, "policy_kwargs['net_arch'] is [8, -1]"),
        ({"net_arch": [8.5]}, "policy_kwargs['net_arch'] is [8.5]"),
        ({"net_arch": {"pi": [8], "qf": "x"}}, "policy_kwargs['net_arch']['qf'] is 'x'"),
        ({"net_arch": [8], "n_critics": 0}, "policy_kwargs['n_critics'] is 0"),
        ({"net_arch": [8], "optimizer_kwargs": {"eps": math.inf}}, "policy_kwargs['optimizer_kwargs']['eps'] is inf"),
        (
            {"net_arch": [8], "optimizer_kwargs": {"x": functools.reduce(lambda inner, _: [inner], range(40), 1)}},
            "nests deeper",
        ),
        ({"net_arch": [8], "foo": 1}, "unexpected keyword argument 'foo'"),
        ({"net_arch": [8], "optimizer_kwargs": {"betas": "ab"}}, "cannot build a TD3Policy from policy_kwargs"),
    ],
)
def test_policy_kwargs_entries_are_checked(
    saved: dict[str, Path], tmp_path: Path, policy_kwargs: dict[str, Any], named: str
) -> None:
    bad = rewritten(saved["TD3"], tmp_path / "bad.zip", lambda data: data.update(policy_kwargs=policy_kwargs))
    assert named in refusal(bad)


@pytest.mark.parametrize(
    ("shape", "named"), [(5, "observation_space['_shape'] is 5"), (["a"], "['_shape'] is ['a']"), ([-3], "is [-3]")]
)
def test_space_shapes_are_checked(saved: dict[str, Path], tmp_path: Path, shape: Any, named: str) -> None:
    bad = rewritten(saved["TD3"], tmp_path / "bad.zip", lambda data: data["observation_space"].update(_shape=shape))
    assert named in refusal(bad)


@pytest.mark.parametrize(("key", "value"), [("num_timesteps", -5), ("num_timesteps", True), ("_n_updates", "3")])
def test_counters_are_checked(saved: dict[str, Path], tmp_path: Path, key: str, value: Any) -> None:
    bad = rewritten(saved["TD3"], tmp_path / "bad.zip", lambda data: data.update({key: value}))
    assert f"the file's {key} is {value!r}; it must be an integer >= 0" in refusal(bad)


# Weights: finite, in torch's zip format, and within the limits.


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_weights_that_are_not_finite_are_refused_naming_the_tensor(
    saved: dict[str, Path], tmp_path: Path, value: float
) -> None:
    with zipfile.ZipFile(saved["TD3"]) as archive, archive.open("policy.pth") as weights:
        state = th.load(weights, weights_only=True)
    state["actor.mu.0.weight"] = th.full_like(state["actor.mu.0.weight"], value)
    bad = rewritten(saved["TD3"], tmp_path / "bad.zip", policy_pth=torch_bytes(state))
    assert "policy.pth's actor.mu.0.weight holds NaN or infinite values" in refusal(bad)


def test_an_optimizer_state_that_is_not_finite_is_refused(saved: dict[str, Path], tmp_path: Path) -> None:
    with zipfile.ZipFile(saved["TD3"]) as archive, archive.open("critic.optimizer.pth") as weights:
        state = th.load(weights, weights_only=True)
    state["state"][0]["exp_avg"] = state["state"][0]["exp_avg"] * math.nan
    bad = write_zip(tmp_path / "bad.zip", {**members_of(saved["TD3"]), "critic.optimizer.pth": torch_bytes(state)})
    assert "critic.optimizer.pth's state.0.exp_avg holds NaN" in refusal(bad)


def test_an_optimizer_state_of_other_shapes_starts_afresh(saved: dict[str, Path], tmp_path: Path) -> None:
    with zipfile.ZipFile(saved["TD3"]) as archive, archive.open("critic.optimizer.pth") as weights:
        state = th.load(weights, weights_only=True)
    state["state"][0]["exp_avg"] = th.zeros(5, 5)
    bad = write_zip(tmp_path / "bad.zip", {**members_of(saved["TD3"]), "critic.optimizer.pth": torch_bytes(state)})
    with pytest.warns(UserWarning, match=r"critic\.optimizer does not fit .*exp_avg has shape \(5, 5\)"):
        model = safe_load(bad, TD3, "Pendulum-v1", device="cpu")
    assert model.critic.optimizer.state_dict()["state"] == {}


def legacy_format(payload: object) -> bytes:
    buffer = io.BytesIO()
    th.save(payload, buffer, _use_new_zipfile_serialization=False)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("member", "content", "reason"),
    [
        ("policy.pth", b"garbage", "policy.pth is not a torch file in zip format"),
        ("policy.pth", "legacy", "policy.pth is not a torch file in zip format"),
        ("pytorch_variables.pth", "long pickle", "'pytorch_variables.pth/archive/data.pkl' declares"),
        ("pytorch_variables.pth", "bomb", "'pytorch_variables.pth/archive/data/0' declares"),
    ],
)
def test_weights_in_another_format_or_over_the_limits_are_refused(
    saved: dict[str, Path], tmp_path: Path, member: str, content: Any, reason: str
) -> None:
    contents = members_of(saved["TD3"])
    if content == "legacy":
        content = legacy_format(th.load(io.BytesIO(contents[member]), weights_only=True))
    elif content == "long pickle":  # a pickle is parsed into Python objects many times its size
        content = torch_bytes({"padding": "x" * (9 * MIB)})
    elif content == "bomb":
        content = write_zip(
            tmp_path / "inner.zip", {"archive/data.pkl": b"\x80\x02}q\x00."}, {"archive/data/0": GIB}
        ).read_bytes()
    bad = write_zip(tmp_path / "bad.zip", {**contents, member: content})
    assert reason in refusal(bad)
