defaults:
  - calt_setting_c_config
  - _self_

# RL benchmark setting (c): the 5.2 turn, payload 0.25-0.75 kg, stiffness x0.5-2
# From train/protocol.py SETTINGS['c']. calt_env.benchmarl builds
# TransportTorchEnv(scenario, n_agents=n_agents, max_steps=max_steps, **overrides,
# return_state=True); num_envs is the experiment's.
scenario: paper-5.2
n_agents: 2
# the horizon: 1000 steps of 0.01 s
max_steps: 1000
# TransportConfig fields beside the scenario's own (ranges: [low, high], drawn per episode)
overrides:
  payload_mass: [0.25, 0.75]
  stiffness_scale_range: [0.5, 2.0]
  initial_position_noise: 0.01
  initial_angle_noise: 0.02
  initial_deformation_noise: 0.005
  observe_attitude: true
# the ParallelEnv's numeric infos under (agents, info), logged by BenchMARL as means
infos: false
# render_mode rgb_array: BenchMARL's evaluation videos of environment 0 (slow)
render: false
# rewards times this factor as the learner sees them (a TorchRL RewardScaling); 1: as is
reward_scale: 1.0
# SB3 VecNormalize's preprocessing, statistics pooled over envs and agents
# (calt_env.normalization); normalize_gamma: the running return's discount
normalize: false
normalize_gamma: 0.99
normalize_rewards: true
