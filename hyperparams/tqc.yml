# TQC with the stochastic parameterised squash tanh(k (u - x0)) (sb3-paramact), in rl-zoo3's format.
#
# Tuned settings: rl-zoo3 2.9.2's own tqc.yml entries for these three tasks, unchanged except for the
# policy (rl-zoo3's 'MlpPolicy' -> 'ParamTanhPolicy') and the ParamActivationCallback entry. rl-zoo3's
# Pendulum-v1 entry sets only n_timesteps, policy and learning_rate (TQC's defaults for the rest).
# The paper (Hossny et al.) gives no TQC settings: its section 4.1 describes DDPG.
# BipedalWalker-v3 uses gSDE (use_sde, use_expln), as rl-zoo3 tunes it; the squash's log-probability is exact
# with gSDE too (see sb3_paramact.distributions).
# TQC is sb3-contrib's: pip install "sb3-paramact[contrib]".
#
# The classic baseline (the classic head's FC -> tanh -> FC before the Gaussian mean, same parameter count)
# is one switch away:
#   python -m rl_zoo3.train --algo tqc ... -params "policy:'ClassicTanhPolicy'"
# Policy names are registered by `--gym-packages sb3_paramact`.
# ParamActivationCallback logs paramact/... TensorBoard tags; actuator_names label each action dimension.

Pendulum-v1:
  n_timesteps: 20000
  policy: 'ParamTanhPolicy'
  learning_rate: !!float 1e-3
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 1000
        figure_freq: 5000
        actuator_names: ['torque']

LunarLanderContinuous-v3:
  n_timesteps: !!float 5e5
  policy: 'ParamTanhPolicy'
  learning_rate: lin_7.3e-4
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  gamma: 0.99
  tau: 0.01
  train_freq: 1
  gradient_steps: 1
  learning_starts: 10000
  policy_kwargs:
    net_arch: [400, 300]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 5000
        figure_freq: 50000
        actuator_names: ['main_engine', 'lateral_engine']

BipedalWalker-v3:
  n_timesteps: !!float 5e5
  policy: 'ParamTanhPolicy'
  learning_rate: !!float 7.3e-4
  buffer_size: 300000
  batch_size: 256
  ent_coef: 'auto'
  gamma: 0.98
  tau: 0.02
  train_freq: 64
  gradient_steps: 64
  learning_starts: 10000
  use_sde: True
  policy_kwargs:
    log_std_init: -3
    net_arch: [400, 300]
    use_expln: True
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 10000
        figure_freq: 100000
        actuator_names: ['hip1', 'knee1', 'hip2', 'knee2']
