"""rl-zoo3: the packaged hyperparameter registry, the model builder, ``sb3-paramact hyperparams`` and ``zoo``."""
