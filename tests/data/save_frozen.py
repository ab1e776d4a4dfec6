"""Write the test files saved while ``freeze_trunk`` is on (tiny TD3 ParamTanhPolicy, net_arch=[8], Pendulum-v1).

``td3_frozen_trunk.zip`` (this version)::

    python tests/data/save_frozen.py tests/data/td3_frozen_trunk.zip

``td3_frozen_trunk_ac0c874.zip`` (the release before the fix, whose frozen files SB3 cannot load)::

    mkdir /tmp/old && git archive ac0c874 | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old python tests/data/save_frozen.py tests/data/td3_frozen_trunk_ac0c874.zip
"""

import sys

from stable_baselines3 import TD3

import sb3_paramact  # registers the policy names
from sb3_paramact.heads.freezing import freeze_trunk

if __name__ == "__main__":
    print("sb3_paramact from", sb3_paramact.__file__)
    model = TD3(
        "ParamTanhPolicy",
        "Pendulum-v1",
        policy_kwargs={"net_arch": [8]},
        learning_starts=50,
        batch_size=32,
        seed=0,
        device="cpu",
    )
    model.learn(100)
    freeze_trunk(model)
    model.learn(60, reset_num_timesteps=False)
    model.save(sys.argv[1])
    try:
        TD3.load(sys.argv[1], device="cpu")
        print("TD3.load: loaded")
    except Exception as error:  # the old release's file: KeyError: 'policy.optimizer'
        print("TD3.load failed:", type(error).__name__, error)
