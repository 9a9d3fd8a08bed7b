# @package _global_
# DQN on MountainCar-v0 (-1 a step, 200-step cap) at the RL Baselines3 Zoo's tuned settings
# (hyperparams/dqn.yml, MountainCar-v0): 120k env steps, Adam lr 4e-3, batch 128, buffer 10k,
# learning starts at 1000 steps, gamma 0.98, target copied every 600 steps, 8 gradient steps
# every 16 steps, epsilon 1 -> 0.07 over the first 20 %, a 256-256 ReLU network.
# Zoo anchor: -100.85 +- 9.93 (its evaluation of the trained agent); CleanRL's default DQN
# settings give -194.95 at 500k (they mostly fail).
#
#   python -m introspective_dqn.train -m +experiment=dqn_mountaincar
#   python scripts/dqn_anchor.py multirun/DATE/TIME --at 120000 --baseline shaping=none
#
# Differences from the Zoo's DQN (docs/deviations.md): the TD loss is the mean squared error
# (CleanRL's; SB3 uses the Huber loss) and the gradient norm is clipped at 10 (SB3's default too).
defaults:
  - override /env: mountaincar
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
  lr: 4.0e-3
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  target_update: 600
  train_frequency: 16
  gradient_steps: 8
  exploration_fraction: 0.2
  eps_start: 1.0
  eps_end: 0.07
train:
  episodes: null
  frames: 120000
seed: 0
population: 30
demos: null
logging:
  progress: false

hydra:
  sweeper:
    params:
      shaping: none,introspective
