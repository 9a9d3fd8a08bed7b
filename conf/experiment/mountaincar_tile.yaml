# @package _global_
# MountainCar-v0 (-1 a step, 200-step cap), tile-coded Q(lambda) vs introspective Q(lambda), with
# Sutton & Barto (2018, sec. 10.1 and 12.7)'s settings: 8 tilings of 8 x 8 (asymmetric offsets),
# alpha = 0.5/8 per tile (agent.alpha=0.5 spread over the 8 active tiles: agent.normalize_alpha),
# gamma = 1, epsilon = 0, weights at 0 (optimistic against -1 rewards: the exploration), lambda 0.9.
#
#   python -m introspective_dqn.train -m +experiment=mountaincar_tile
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping=none
#
# The tiles are conf/env_qfunction/mountaincar_tile.yaml's (any qfunction=tile run on the env
# gets them); pinned here too. 500 episodes x 30 seeds (population=30 as one batch).
# Sparser still: env.reward_delay=K pays the summed reward every K steps (docs/deviations.md).
defaults:
  - override /env: mountaincar
  - override /agent: q_lambda
  - override /qfunction: tile
  - override /shaping: introspective
  - override /similarity: raw
  - override /hydra/launcher: population
  - _self_

agent:
  gamma: 1.0
  lam: 0.9
  alpha: 0.5
  normalize_alpha: true
  epsilon: 0.0
qfunction:
  layout: grid
  n_tilings: 8
  bins: 8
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
