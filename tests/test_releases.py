"""Files saved by earlier releases load with today's layout: their pickles name the flat modules of 0.1.0/0.2.0.

``tests/data/release_0.2.0_*.zip`` (made by ``tests/data/save_release.py`` at the last commit of the flat
layout) name ``sb3_paramact.sac_policies``, ``sb3_paramact.tqc_policies`` and ``sb3_paramact.policies``; the
``layout_v*`` and ``td3_frozen_trunk*`` files (``test_layout.py``, ``test_safe_load.py``) name the latter too.
"""

from __future__ import annotations

import base64
import importlib
import json
import re
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from sb3_contrib import TQC
from stable_baselines3 import DDPG, SAC, TD3

import sb3_paramact
from sb3_paramact import CAPSSAC, CAPSTD3
from sb3_paramact._moved import MOVED_MODULES, PUBLIC_ALIASES
from sb3_paramact.common.safe_load import safe_load

DATA = Path(__file__).parent / "data"
RELEASE = {"sac_ParamTanhPolicy": SAC, "sac_ClassicTanhPolicy": SAC, "tqc_ParamTanhPolicy": TQC,
           "capstd3_ParamTanhPolicy": CAPSTD3, "capssac_ClassicTanhPolicy": CAPSSAC}  # fmt: skip
EVERY_FILE = sorted(DATA.glob("*.zip"))
CLASS_OF_FILE = {"ddpg": DDPG, "td3": TD3, "sac": SAC, "tqc": TQC, "capstd3": CAPSTD3, "capssac": CAPSSAC}


def _named_modules(path: Path) -> set[str]:
    data = json.loads(zipfile.ZipFile(path).read("data"))
    return {
        match.decode()
        for value in data.values()
        if isinstance(value, dict) and ":serialized:" in value
        for match in re.findall(rb"sb3_paramact[.\w]*", base64.b64decode(value[":serialized:"]))
    }


def _algo_of(path: Path) -> type:
    key = next(name for name in CLASS_OF_FILE if f"_{name}_" in path.name)
    return CLASS_OF_FILE[key]


@pytest.mark.parametrize("name", sorted(RELEASE))
def test_a_0_2_0_model_of_every_family_loads_with_the_same_actions(name: str) -> None:
    path = DATA / f"release_0.2.0_{name}.zip"
    assert _named_modules(path) & set(MOVED_MODULES)  # the file names a module that has moved since
    expected = np.load(DATA / "release_0.2.0_actions.npz")
    model = RELEASE[name].load(path, device="cpu")
    assert type(model) is RELEASE[name]
    assert not type(model.policy).__module__.startswith(tuple(MOVED_MODULES))  # today's class, from its new home
    actions, _ = model.predict(expected["obs"], deterministic=True)
    np.testing.assert_allclose(actions, expected[f"release_0.2.0_{name}"], atol=1e-6)


@pytest.mark.parametrize("path", EVERY_FILE, ids=lambda p: p.name)
def test_every_model_file_of_the_test_data_loads_with_load_and_safe_load(path: Path) -> None:
    algo = _algo_of(path) if not path.name.startswith("td3_frozen") else TD3
    safe = safe_load(path, algo, "Pendulum-v1", device="cpu")
    if "ac0c874" in path.name:  # saved without the actor's optimizer: only safe_load reads it (test_safe_load.py)
        assert np.isfinite(safe.predict(np.zeros((2, 3), dtype=np.float32), deterministic=True)[0]).all()
        return
    model = algo.load(path, device="cpu")
    assert type(safe.policy) is type(model.policy)
    obs = np.zeros((2, 3), dtype=np.float32)
    np.testing.assert_allclose(safe.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("old", sorted(MOVED_MODULES))
def test_every_old_module_path_imports_the_module_that_holds_its_code(
    old: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delitem(sys.modules, old, raising=False)  # imported by an earlier test: import it afresh
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED_MODULES[old])
    assert module.__spec__ is not None and module.__spec__.name == MOVED_MODULES[old]
    warned = any(issubclass(w.category, DeprecationWarning) and MOVED_MODULES[old] in str(w.message) for w in caught)
    assert warned is (old not in PUBLIC_ALIASES)


def test_an_old_path_loads_in_a_fresh_process_without_importing_the_package_first() -> None:
    # SB3 unpickles ``sb3_paramact.sac_policies.ParamTanhSACPolicy`` in a process that never imported the package.
    code = (
        "from stable_baselines3 import SAC; "
        f"m = SAC.load({str(DATA / 'release_0.2.0_sac_ParamTanhPolicy.zip')!r}, device='cpu'); "
        "print(type(m.policy).__module__)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "sb3_paramact.sac.policies"
    assert sb3_paramact.__version__
