# @package _global_
# Acrobot-v1 (-1 a step, 0 on the terminal step, 500-step cap), tile-coded Q(lambda) vs
# introspective Q(lambda). Agent settings after Sutton (1996)'s Acrobot: gamma = 1, epsilon = 0,
# lambda = 0.9, weights at 0; alpha = 0.2 spread over the active tiles (agent.normalize_alpha).
#
#   python -m introspective_dqn.train -m +experiment=acrobot_tile
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping=none
#
# Tiles (conf/env_qfunction/acrobot_tile.yaml, pinned here too): the 6-D observation's full grid
# does not fit a population (340 MB a member), so 8 2-D 10 x 10 tilings per variable pair: 120
# active tiles, 14520 features, 5.2 MB of weights at population 30 (docs/deviations.md).
# 500 episodes x 30 seeds (population=30 as one batch).
defaults:
  - override /env: acrobot
  - override /agent: q_lambda
  - override /qfunction: tile
  - override /shaping: introspective
  - override /similarity: raw
  - override /hydra/launcher: population
  - _self_

agent:
  gamma: 1.0
  lam: 0.9
  alpha: 0.2
  normalize_alpha: true
  epsilon: 0.0
qfunction:
  layout: pairs
  n_tilings: 8
  bins: 10
  init: 0.0
train:
  episodes: 500
seed: 0
population: 30
demos: null
logging:
  progress: false

hydra:
  sweeper:
    params:
      shaping: none,introspective
