"""Each private SB3 member the package relies on still exists and behaves as the package expects."""

from __future__ import annotations

import ast
import contextlib
import importlib
import importlib.util
import inspect
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.logger import HumanOutputFormat
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecTransposeImage

import sb3_paramact
from sb3_paramact import ParamTanhPolicy
from sb3_paramact.common.sb3_compat import (
    PRIVATE_MEMBERS,
    PRIVATE_NAMES,
    keep_float64_observations,
    require,
    stdout_key,
    wrap_env,
)


class ImageEnv(gym.Env[np.ndarray, np.ndarray]):
    """Channels-last images, as SB3 transposes them."""

    observation_space = gym.spaces.Box(0, 255, shape=(36, 36, 3), dtype=np.uint8)
    action_space = gym.spaces.Box(-1, 1, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, True, {}


@pytest.mark.parametrize("name", sorted(PRIVATE_MEMBERS))
def test_every_private_member_is_there_with_the_expected_parameters(name: str) -> None:
    assert callable(require(name))


def test_a_changed_member_gets_an_error_that_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(HumanOutputFormat, "_truncate", lambda self, text, extra: text)
    with pytest.raises(RuntimeError, match=r"changed HumanOutputFormat\._truncate"):
        stdout_key("x")
    monkeypatch.delattr(HumanOutputFormat, "_truncate")
    with pytest.raises(RuntimeError, match=r"no longer has HumanOutputFormat\._truncate"):
        stdout_key("x")


def test_wrap_env_vectorises_and_transposes_images_like_sb3() -> None:
    vec = wrap_env(gym.make("Pendulum-v1"))
    assert isinstance(vec, DummyVecEnv) and vec.num_envs == 1
    image = wrap_env(ImageEnv())
    assert isinstance(image, VecTransposeImage) and isinstance(image, VecEnv)
    assert image.observation_space.shape[0] == 3  # channels first


def test_stdout_key_truncates_long_keys() -> None:
    assert stdout_key("short") == "short"
    long = "k" * 80
    assert len(stdout_key(long)) < len(long) and stdout_key(long).startswith("k")


def test_float64_observations_reach_the_features_extractor() -> None:
    env = gym.make("Pendulum-v1")
    policy = ParamTanhPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[8]).to(th.float64)
    seen: list[th.dtype] = []
    policy.actor.features_extractor.register_forward_hook(lambda m, i, o: seen.append(i[0].dtype))
    obs = th.tensor(np.array([[1.0, 0.0, 0.5]]), dtype=th.float64)
    with pytest.raises(RuntimeError):  # SB3's own path casts to float32, which float64 layers refuse
        policy.actor(obs)
    assert seen[-1] == th.float32
    keep_float64_observations(policy)
    assert policy.actor(obs).dtype == th.float64
    assert seen[-1] == th.float64


#: Private names of the package's own that those libraries happen to use too (not SB3's members).
OWN_NAMES = {
    "_dtype": "ScaledActionWrapper's own attribute (common/wrappers.py)",
    "_version": "ParamTanh's layout version and torch's tensor version counter",
}
LIBRARIES = ("stable_baselines3", "sb3_contrib", "rl_zoo3")


def _private_names_used(root: Path) -> dict[str, set[str]]:
    names: dict[str, set[str]] = {}
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            name = node.attr if isinstance(node, ast.Attribute) else getattr(node, "name", None)
            if isinstance(name, str) and name.startswith("_") and not name.startswith("__"):
                names.setdefault(name, set()).add(str(path.relative_to(root)))
    for _owner, attribute, _parameters in PRIVATE_MEMBERS.values():  # the members require() reads by string
        if attribute.startswith("_"):
            names.setdefault(attribute, set()).add("common/sb3_compat.py")
    return names


def _library_source(library: str) -> str:
    root = Path(importlib.import_module(library).__file__ or "").parent
    return "\n".join(path.read_text(encoding="utf-8") for path in sorted(root.rglob("*.py")))


def test_every_private_name_the_package_shares_with_sb3_is_listed() -> None:
    used = _private_names_used(Path(sb3_paramact.__file__).parent)
    sources = [_library_source(library) for library in LIBRARIES if importlib.util.find_spec(library)]
    shared = {
        name: files
        for name, files in used.items()
        if any(re.search(rf"(def {name}\b|\.{name}\b)", source) for source in sources)
    }
    unlisted = {name: sorted(files) for name, files in shared.items() if name not in PRIVATE_NAMES | OWN_NAMES}
    assert not unlisted, f"list these in sb3_compat.PRIVATE_NAMES (or OWN_NAMES here): {unlisted}"


def test_the_scan_sees_a_private_name_used_anywhere(tmp_path: Path) -> None:
    (tmp_path / "m.py").write_text("def f(model):\n    return model._last_obs\n", encoding="utf-8")
    assert _private_names_used(tmp_path)["_last_obs"] == {"m.py"}


def _owner_has(owner: type, name: str) -> bool:
    if hasattr(owner, name):
        return True
    # An instance attribute: assigned in the source of a class of the owner's MRO.
    for cls in owner.__mro__:
        with contextlib.suppress(OSError, TypeError):
            if re.search(rf"self\.{name}\b\s*(:[^=]*)?[+\-]?=", inspect.getsource(cls)):
                return True
    return False


@pytest.mark.parametrize("name", sorted(PRIVATE_NAMES))
def test_every_listed_private_name_exists_in_the_installed_versions(name: str) -> None:
    dotted, _why = PRIVATE_NAMES[name]
    module, _, cls = dotted.rpartition(".")
    owner = getattr(pytest.importorskip(module), cls)
    assert _owner_has(owner, name), f"{dotted} has no {name} in the installed version"


def test_a_missing_private_name_is_seen() -> None:
    assert not _owner_has(HumanOutputFormat, "_no_such_member")
    assert _owner_has(TD3, "_last_obs") and _owner_has(TD3, "_n_updates")
