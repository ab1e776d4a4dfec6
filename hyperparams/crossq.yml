# CrossQ with the stochastic parameterised squash tanh(k (u - x0)) (sb3-paramact), in rl-zoo3's format.
#
# Tuned settings: rl-zoo3 2.9.2's own crossq.yml entries for these three tasks, unchanged except for the
# policy (rl-zoo3's 'MlpPolicy' -> 'ParamTanhPolicy'), policy_kwargs written as a mapping, and the
# ParamActivationCallback entry. Where rl-zoo3's entry sets no net_arch, CrossQ's default applies
# (actor [256, 256], critic [1024, 1024]).
# The paper (Hossny et al.) gives no CrossQ settings: its section 4.1 describes DDPG.
# CrossQ is sb3-contrib's: pip install "sb3-paramact[contrib]".
#
# The classic baseline (the classic head's FC -> tanh -> FC before the Gaussian mean, same parameter count)
# is one switch away:
#   python -m rl_zoo3.train --algo crossq ... -params "policy:'ClassicTanhPolicy'"
# Policy names are registered by `--gym-packages sb3_paramact`.
# ParamActivationCallback logs paramact/... TensorBoard tags; actuator_names label each action dimension.

Pendulum-v1:
  n_timesteps: 20000
  policy: 'ParamTanhPolicy'
  policy_delay: 2
  policy_kwargs:
    net_arch: [256, 256]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 1000
        figure_freq: 5000
        actuator_names: ['torque']

LunarLanderContinuous-v3:
  n_timesteps: !!float 2e5
  policy: 'ParamTanhPolicy'
  buffer_size: 1000000
  learning_starts: 10000
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 5000
        figure_freq: 50000
        actuator_names: ['main_engine', 'lateral_engine']

BipedalWalker-v3:
  n_timesteps: !!float 2e5
  policy: 'ParamTanhPolicy'
  buffer_size: 300000
  gamma: 0.98
  learning_starts: 10000
  policy_kwargs:
    net_arch:
      pi: [256, 256]
      qf: [1024, 1024]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 10000
        figure_freq: 100000
        actuator_names: ['hip1', 'knee1', 'hip2', 'knee2']
