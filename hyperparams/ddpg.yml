# DDPG with the parameterised tanh actor head (sb3-paramact), in rl-zoo3's format.
#
# Settings of Hossny et al., section 4.1, identical for every task and for both actor variants:
# Adam with learning rate 1e-3 for actor and critic and moments (0.9, 0.999), gamma 0.99, tau 0.005,
# replay buffer 1e6, Gaussian exploration noise with sigma 0.25.
# SB3 adds the noise to the squashed action in [-1, 1] (before mapping it to the action bounds, e.g.
# Pendulum's [-2, 2]), so noise_std 0.25 is sigma 0.25 relative to the tanh output, as in the paper.
# Not stated in the paper, taken from rl-zoo3's DDPG entries: budgets (n_timesteps), learning_starts,
# train_freq, gradient_steps and net_arch [400, 300]; batch_size is SB3's default (256).
#
# The classic baseline (paper's ClassicTanh head, same parameter count) is one switch away:
#   python -m rl_zoo3.train ... -params "policy:'ClassicTanhPolicy'"
# Policy names are registered by `--gym-packages sb3_paramact`.
# ParamActivationCallback logs paramact/... TensorBoard tags; actuator_names label each action dimension.

Pendulum-v1:
  n_timesteps: 20000
  policy: 'ParamTanhPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 1000000
  learning_starts: 10000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.25
  policy_kwargs:
    net_arch: [400, 300]
    optimizer_kwargs:
      betas: [0.9, 0.999]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 1000
        figure_freq: 5000
        actuator_names: ['torque']

LunarLanderContinuous-v3:
  n_timesteps: !!float 3e5
  policy: 'ParamTanhPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 1000000
  learning_starts: 10000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.25
  policy_kwargs:
    net_arch: [400, 300]
    optimizer_kwargs:
      betas: [0.9, 0.999]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 5000
        figure_freq: 50000
        actuator_names: ['main_engine', 'lateral_engine']

BipedalWalker-v3:
  n_timesteps: !!float 1e6
  policy: 'ParamTanhPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 1000000
  learning_starts: 10000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.25
  policy_kwargs:
    net_arch: [400, 300]
    optimizer_kwargs:
      betas: [0.9, 0.999]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 10000
        figure_freq: 100000
        actuator_names: ['hip1', 'knee1', 'hip2', 'knee2']
