# introspective-dqn: top-level config. One group per module; see introspective_dqn/config.py
# for the typed schemas (unknown keys and out-of-range values fail at once).
defaults:
  - config_schema
  - env: cartpole
  - agent: q_lambda
  - qfunction: tile
  - shaping: none
  - similarity: raw
  - _self_

seed: 0
population: 1
device: cpu
threads: 1
demos: null

train:
  episodes: 200
  frames: null

logging:
  tensorboard: true
  progress: true
  log_every: 1000

hydra:
  job:
    chdir: false
