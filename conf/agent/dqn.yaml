# @package _global_
# DQN from TorchRL parts (Collector, ReplayBuffer+LazyTensorStorage, DQNLoss, HardUpdate,
# EGreedyModule); CleanRL's CartPole defaults. On env=cartpole the CartPole-v1 500-step cap comes
# with it (conf/env_agent/cartpole_dqn.yaml).
defaults:
  - /agent/dqn_schema@agent
  - _self_
agent:
  name: dqn
  gamma: 0.99
  lr: 2.5e-4
  buffer_size: 10000
  batch_size: 128
  learning_starts: 10000
  train_frequency: 10     # env frames per collector batch
  gradient_steps: 1       # gradient steps per batch (the RL Zoo's gradient_steps)
  target_update: 500      # env frames between target syncs (tau=1: HardUpdate)
  tau: 1.0
  double_dqn: false
  eps_start: 1.0
  eps_end: 0.05
  exploration_fraction: 0.5
  estimator: td0          # td0 | td_lambda (SliceSampler [B, T] slices)
  lmbda: 0.9
  slice_len: 8
  total_frames: 50000     # run length when train.frames is null (DQN ignores train.episodes)
  max_grad_norm: 10.0
  sil_weight: 0.0        # self-imitation loss from the queue (Oh et al. 2018), weight of 1/2 max(R - Q, 0)^2; 0 = off
  learner: auto           # torchrl (DQNLoss, one member) | stacked (P members in one process) | auto
