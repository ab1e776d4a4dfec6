# DDPG with CAPS smoothness regularisation (Mysore et al., ICRA 2021) and the parameterised tanh actor
# head (sb3-paramact), in rl-zoo3's format: sb3_paramact.caps.CAPSDDPG.
#
# Each entry is the ddpg.yml entry of the same env (the settings of Hossny et al., section 4.1; see that
# file) plus the three CAPS settings; tests/test_caps.py checks that nothing else differs.
#   caps_temporal_weight  lambda_T, weight of L_T = mean ||pi(s_t) - pi(s_t+1)||_2 (0 turns it off)
#   caps_spatial_weight   lambda_S, weight of L_S = mean ||pi(s) - pi(s~)||_2, s~ ~ N(s, sigma_S^2) (0 turns it off)
#   caps_spatial_std      sigma_S, in observation units
# Values: sb3_paramact.caps.CAPS_DEFAULTS (README, "CAPS smoothing", says where they come from).
#
# rl-zoo3's --algo choices do not include caps_ddpg; run it through sb3-paramact, which adds it:
#   sb3-paramact zoo train --algo caps_ddpg --env Pendulum-v1 --conf-file "$(sb3-paramact hyperparams caps_ddpg)"
# Any actor head: -params "policy:'ClassicTanhPolicy'" or -params "policy:'MlpPolicy'".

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
  caps_temporal_weight: 1.0
  caps_spatial_weight: 1.0
  caps_spatial_std: 0.05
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
  caps_temporal_weight: 1.0
  caps_spatial_weight: 1.0
  caps_spatial_std: 0.05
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
  caps_temporal_weight: 1.0
  caps_spatial_weight: 1.0
  caps_spatial_std: 0.05
  policy_kwargs:
    net_arch: [400, 300]
    optimizer_kwargs:
      betas: [0.9, 0.999]
  callback:
    - sb3_paramact.callbacks.ParamActivationCallback:
        log_freq: 10000
        figure_freq: 100000
        actuator_names: ['hip1', 'knee1', 'hip2', 'knee2']
