"""Loading SB3 files of unknown origin: the weights and plain settings come back, no code from the file runs."""

from __future__ import annotations

import argparse
import base64
import io
import json
import pathlib
import pickle
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, TD3
from torch import nn

import sb3_paramact
from sb3_paramact.common.safe_load import file_algorithms, load_weights, safe_load
from sb3_paramact.heads.freezing import freeze_trunk

DATA = Path(__file__).resolve().parent / "data"
OBS = np.random.default_rng(0).normal(size=(16, 3)).astype(np.float32)


def trained(algo: type[TD3], policy: str = "ParamTanhPolicy", **policy_kwargs: Any) -> TD3:
    model = algo(
        policy,
        "Pendulum-v1",
        policy_kwargs={"net_arch": [8], **policy_kwargs},
        learning_starts=40,
        batch_size=16,
        gamma=0.97,
        seed=0,
        device="cpu",
    )
    model.learn(100)
    return model


class WritesAFile:
    """Unpickling this writes a marker file: what a crafted model file could do on ``TD3.load``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return pathlib.Path.write_text, (self.marker, "code from the file ran")


def crafted(source: Path, target: Path, key: str, payload: object) -> Path:
    """A copy of the SB3 file ``source`` whose ``data[key]`` is the pickle of ``payload``."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    data[key] = {":type:": "<class 'abc.ABCMeta'>", ":serialized:": base64.b64encode(pickle.dumps(payload)).decode()}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    return target


@pytest.mark.parametrize("algo", [TD3, DDPG])
@pytest.mark.parametrize(("policy", "policy_kwargs"), [("ParamTanhPolicy", {"k_range": (0.2, 9.0)}), ("MlpPolicy", {})])
def test_safe_load_gives_back_the_saved_model(
    algo: type[TD3], policy: str, policy_kwargs: dict, tmp_path: Path
) -> None:
    model = trained(algo, policy, **policy_kwargs)
    model.save(tmp_path / "model.zip")
    loaded = safe_load(tmp_path / "model.zip", algo, "Pendulum-v1", device="cpu")
    assert type(loaded.policy) is type(model.policy) and type(loaded) is algo
    assert loaded.gamma == 0.97 and loaded.batch_size == 16 and loaded.learning_starts == 40
    assert loaded.num_timesteps == model.num_timesteps == 100 and loaded._n_updates == model._n_updates
    for (name, a), b in zip(model.policy.state_dict().items(), loaded.policy.state_dict().values()):
        assert th.equal(a, b), name
    for name in ("actor", "critic"):
        saved, restored = getattr(model, name).optimizer.state_dict(), getattr(loaded, name).optimizer.state_dict()
        assert all(th.equal(saved["state"][i]["exp_avg"], restored["state"][i]["exp_avg"]) for i in saved["state"])
    np.testing.assert_array_equal(model.predict(OBS, deterministic=True)[0], loaded.predict(OBS, deterministic=True)[0])
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded.num_timesteps == 120


def test_classes_in_policy_kwargs_come_back_from_the_known_list(tmp_path: Path) -> None:
    model = trained(TD3, activation_fn=nn.Tanh, optimizer_class=th.optim.AdamW, optimizer_kwargs={"weight_decay": 0.1})
    model.save(tmp_path / "model.zip")
    loaded = safe_load(tmp_path / "model.zip", TD3, gym.make("Pendulum-v1"), device="cpu")
    assert loaded.policy.activation_fn is nn.Tanh
    assert isinstance(loaded.actor.optimizer, th.optim.AdamW)
    assert loaded.actor.optimizer.param_groups[0]["weight_decay"] == 0.1
    np.testing.assert_array_equal(model.predict(OBS, deterministic=True)[0], loaded.predict(OBS, deterministic=True)[0])


def test_a_crafted_file_runs_code_in_sb3_load_but_not_in_safe_load(tmp_path: Path) -> None:
    trained(TD3).save(tmp_path / "model.zip")
    marker = tmp_path / "marker.txt"
    bad = crafted(tmp_path / "model.zip", tmp_path / "bad.zip", "policy_class", WritesAFile(marker))

    with pytest.raises(ValueError, match="does more than name a class"):
        safe_load(bad, TD3, "Pendulum-v1", device="cpu")
    assert not marker.exists()

    with pytest.raises(Exception):  # noqa: B017  (what fails after the code ran does not matter)
        TD3.load(bad, device="cpu")
    assert marker.read_text() == "code from the file ran"


def test_a_pickle_in_an_entry_safe_load_does_not_read_stays_unread(tmp_path: Path) -> None:
    model = trained(TD3)
    model.save(tmp_path / "model.zip")
    marker = tmp_path / "marker.txt"
    bad = crafted(tmp_path / "model.zip", tmp_path / "bad.zip", "lr_schedule", WritesAFile(marker))
    loaded = safe_load(bad, TD3, "Pendulum-v1", device="cpu")
    assert not marker.exists()
    np.testing.assert_array_equal(model.predict(OBS, deterministic=True)[0], loaded.predict(OBS, deterministic=True)[0])


@pytest.mark.parametrize(
    ("key", "payload", "match"),
    [
        ("policy_class", pathlib.Path, r"pathlib.*Path is not one of the policies registered on TD3"),
        ("policy_class", th.optim.Adam, "is not one of the policies registered"),
        ("policy_kwargs", {"net_arch": [8], "activation_fn": pathlib.Path}, r"policy_kwargs\['activation_fn'\]"),
    ],
)
def test_unknown_classes_are_refused(tmp_path: Path, key: str, payload: Any, match: str) -> None:
    trained(TD3).save(tmp_path / "model.zip")
    bad = crafted(tmp_path / "model.zip", tmp_path / "bad.zip", key, payload)
    if key == "policy_kwargs":  # SB3 writes str(value) beside the pickle of a dict that holds classes
        with zipfile.ZipFile(bad) as archive:
            members = {name: archive.read(name) for name in archive.namelist()}
        data = json.loads(members["data"])
        data[key].update(net_arch=[8], activation_fn=str(pathlib.Path))
        members["data"] = json.dumps(data).encode()
        with zipfile.ZipFile(bad, "w") as archive:
            for name, content in members.items():
                archive.writestr(name, content)
    with pytest.raises(ValueError, match=match):
        safe_load(bad, TD3, "Pendulum-v1", device="cpu")


def test_the_env_must_match_the_file(tmp_path: Path) -> None:
    trained(TD3).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=r"observation_space has shape \(3,\)"):
        safe_load(tmp_path / "model.zip", TD3, "MountainCarContinuous-v0", device="cpu")


def test_a_file_frozen_by_release_ac0c874_loads_with_a_fresh_actor_optimizer() -> None:
    """``td3_frozen_trunk_ac0c874.zip`` was saved by release ac0c874 while ``freeze_trunk`` was on."""
    path = DATA / "td3_frozen_trunk_ac0c874.zip"
    with pytest.raises(KeyError, match=r"policy\.optimizer"):  # SB3's own load fails on it
        TD3.load(path, device="cpu")
    with pytest.warns(UserWarning, match=r"the saved actor\.optimizer does not fit"):
        model = safe_load(path, TD3, "Pendulum-v1", device="cpu")
    with zipfile.ZipFile(path) as archive, archive.open("policy.pth") as weights:
        saved = th.load(weights, weights_only=True)
    expected = {}  # the saved weights, the heads' layout-1 packed tensors converted to layout 2
    for name, value in saved.items():
        prefix, _, last = name.rpartition(".")
        parts = sb3_paramact.ParamTanh.split_layout_1(value) if last == "packed" else {last: value}
        expected.update({f"{prefix}.{part}": tensor for part, tensor in parts.items()})
    state = model.policy.state_dict()
    assert set(state) == set(expected) and all(th.equal(expected[name], value) for name, value in state.items())
    assert isinstance(model.actor, sb3_paramact.ParamTanhActor) and model.num_timesteps == 160
    freeze_trunk(model)  # and it fine-tunes
    model.learn(60, reset_num_timesteps=False)


def test_load_weights_into_a_model_built_by_hand(tmp_path: Path) -> None:
    model = trained(DDPG)
    model.save(tmp_path / "model.zip")
    fresh = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, device="cpu")
    assert load_weights(tmp_path / "model.zip", fresh) == []
    np.testing.assert_array_equal(model.predict(OBS, deterministic=True)[0], fresh.predict(OBS, deterministic=True)[0])
    wrong = DDPG("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [4]}, device="cpu")
    with pytest.raises(ValueError, match="do not fit ParamTanhPolicy"):
        load_weights(tmp_path / "model.zip", wrong)


def test_a_damaged_pickle_is_refused(tmp_path: Path) -> None:
    trained(TD3).save(tmp_path / "model.zip")
    bad = crafted(tmp_path / "model.zip", tmp_path / "bad.zip", "policy_class", None)
    with zipfile.ZipFile(bad) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    data["policy_class"][":serialized:"] = base64.b64encode(b"\x80\x05\x95garbage").decode()
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(bad, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    with pytest.raises(ValueError, match="'policy_class' is not a valid pickle"):
        safe_load(bad, TD3, "Pendulum-v1", device="cpu")


def with_member(source: Path, target: Path, member: str, payload: object) -> Path:
    """A copy of the SB3 file ``source`` whose ``member`` (a ``.pth``) is ``torch.save(payload)``."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in members.items():
            if name == member:
                buffer = io.BytesIO()
                th.save(payload, buffer)
                content = buffer.getvalue()
            archive.writestr(name, content)
    return target


@pytest.mark.parametrize("member", ["policy.pth", "actor.optimizer.pth"])
def test_weights_that_torch_refuses_give_one_line(tmp_path: Path, member: str) -> None:
    """A ``.pth`` that ``torch.load(weights_only=True)`` refuses: a ValueError in one line naming the entry."""
    trained(TD3).save(tmp_path / "model.zip")
    bad = with_member(tmp_path / "model.zip", tmp_path / "bad.zip", member, {"x": argparse.Namespace(a=1)})
    with pytest.raises(ValueError) as info:
        safe_load(bad, TD3, "Pendulum-v1", device="cpu")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"torch.load(weights_only=True) refuses {member} of {bad}: it holds more than tensors")
    assert "argparse.Namespace" in message


def test_file_algorithms_read_without_unpickling(tmp_path: Path) -> None:
    """The algorithms whose registered policies include the file's class, from the pickle's opcodes alone."""
    from stable_baselines3 import SAC

    algorithms = {"td3": TD3, "ddpg": DDPG, "sac": SAC}
    TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}).save(tmp_path / "td3.zip")
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}).save(tmp_path / "sac.zip")
    assert sorted(file_algorithms(tmp_path / "td3.zip", algorithms)) == ["ddpg", "td3"]
    assert file_algorithms(tmp_path / "sac.zip", algorithms) == ["sac"]
    marker = tmp_path / "ran.txt"
    crafted(tmp_path / "td3.zip", tmp_path / "bad.zip", "policy_class", WritesAFile(marker))
    assert file_algorithms(tmp_path / "bad.zip", algorithms) == [] and not marker.exists()
