"""Made ``release_<version>_*.zip`` and ``release_<version>_actions.npz``: one model of each family, per release.

Run from the repository root, ``python tests/data/save_release.py``. The files are test data: a model saved
by a release names that release's module paths in its pickles (``sb3_paramact.sac_policies``, ...), and must
keep loading, with the same actions, with ``<Algo>.load`` and ``safe_load`` after the package is laid out
anew. The 0.2.0 files were saved by commit 6765bf0, the last one of the flat layout.
"""

import numpy as np
from sb3_contrib import TQC
from stable_baselines3 import SAC

import sb3_paramact
from sb3_paramact.caps import CAPSSAC, CAPSTD3

VERSION = sb3_paramact.__version__
OBS = np.random.default_rng(0).uniform(-1, 1, size=(16, 3)).astype(np.float32) * np.array([1, 1, 8], np.float32)
FAMILIES = (
    (SAC, "ParamTanhPolicy", {"net_arch": [8]}),
    (SAC, "ClassicTanhPolicy", {"net_arch": [8]}),
    (TQC, "ParamTanhPolicy", {"net_arch": [8], "n_critics": 2, "n_quantiles": 5}),
    (CAPSTD3, "ParamTanhPolicy", {"net_arch": [8]}),
    (CAPSSAC, "ClassicTanhPolicy", {"net_arch": [8]}),
)
actions = {}
for algo, policy, kwargs in FAMILIES:
    name = f"release_{VERSION}_{algo.__name__.lower()}_{policy}"
    model = algo(policy, "Pendulum-v1", policy_kwargs=kwargs, learning_starts=50, batch_size=16, seed=0)
    model.learn(150)
    model.save(f"tests/data/{name}.zip")
    actions[name] = model.predict(OBS, deterministic=True)[0]
np.savez(f"tests/data/release_{VERSION}_actions.npz", obs=OBS, **actions)
