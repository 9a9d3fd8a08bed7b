# @package _global_
# DQN on Acrobot-v1 (-1 a step, 500-step cap) at the RL Baselines3 Zoo's tuned settings
# (hyperparams/dqn.yml, Acrobot-v1): 100k env steps, Adam lr 6.3e-4, batch 128, buffer 50k,
# learning from the first step, gamma 0.99, target copied every 250 steps, one gradient step per
# env step (train_freq 4, gradient_steps -1: 4 steps every 4), epsilon 1 -> 0.1 over the first 12 %,
# a 256-256 ReLU network. Zoo anchor: -76.64 +- 11.75 (its evaluation of the trained agent).
#
#   python -m introspective_dqn.train -m +experiment=dqn_acrobot
#   python scripts/dqn_anchor.py multirun/DATE/TIME --at 100000 --baseline shaping=none
#
# Differences from the Zoo's DQN (docs/deviations.md): the TD loss is the mean squared error
# (CleanRL's; SB3 uses the Huber loss) and the gradient norm is clipped at 10 (SB3's default too);
# learning starts after one batch of 128 is in the buffer.
defaults:
  - override /env: acrobot
  - override /agent: dqn
  - override /qfunction: mlp
  - override /shaping: introspective
  - override /similarity: raw
  - override /hydra/launcher: population
  - _self_

qfunction:
  hidden: [256, 256]
agent:
  learner: stacked
  lr: 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update: 250
  train_frequency: 4
  gradient_steps: 4
  exploration_fraction: 0.12
  eps_start: 1.0
  eps_end: 0.1
train:
  episodes: null
  frames: 100000
seed: 0
population: 30
demos: null
logging:
  progress: false

hydra:
  sweeper:
    params:
      shaping: none,introspective
