"""Made ``layout_v<N>_*.zip`` and ``layout_v<N>_actions.npz``: models saved with the heads' layout N.

Run from the repository root, ``python tests/data/save_layout.py``, to save the current layout
(``ParamTanh._version``). The files are test data: a model saved by a release must keep loading, with the
same actions, after any later change of the layout. The layout-1 files were saved by commit 633e957.
"""

import numpy as np
from stable_baselines3 import DDPG, TD3

import sb3_paramact  # noqa: F401
from sb3_paramact.heads.layers import ParamTanh

VERSION = ParamTanh._version
OBS = np.random.default_rng(0).uniform(-1, 1, size=(16, 3)).astype(np.float32) * np.array([1, 1, 8], np.float32)
actions = {}
for algo, policy, kwargs in (
    (TD3, "ParamTanhPolicy", {"net_arch": [8]}),
    (TD3, "ParamTanhPolicy", {"net_arch": [8], "branch_from": "features", "squash": "sigmoid"}),
    (DDPG, "ClassicTanhPolicy", {"net_arch": [8]}),
):
    name = f"layout_v{VERSION}_{algo.__name__.lower()}_{policy}{'_features' if 'branch_from' in kwargs else ''}"
    model = algo(policy, "Pendulum-v1", policy_kwargs=kwargs, learning_starts=50, batch_size=16, seed=0)
    model.learn(150)
    model.save(f"tests/data/{name}.zip")
    actions[name] = model.predict(OBS, deterministic=True)[0]
np.savez(f"tests/data/layout_v{VERSION}_actions.npz", obs=OBS, **actions)
