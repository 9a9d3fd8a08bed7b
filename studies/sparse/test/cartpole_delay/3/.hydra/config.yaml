env:
  name: cartpole
  max_steps: 500
  tile_low:
  - -2.4
  - -3.0
  - -0.2095
  - -3.5
  tile_high:
  - 2.4
  - 3.0
  - 0.2095
  - 3.5
  sigma:
  - 0.48
  - 0.6
  - 0.0419
  - 0.7
  reward_delay: 25
agent:
  name: q_lambda
  gamma: 1.0
  lam: 0.25
  alpha: 0.0625
  normalize_alpha: true
  epsilon: 0.05
  trace_threshold: 0.0001
  max_trace_len: 64
  backend: auto
  sil_weight: 0.05
qfunction:
  name: tile
  n_tilings: 16
  bins: 10
  hash_size: null
  layout: grid
  init: 0.0
shaping:
  name: introspective
  rho: 0.2
  capacity: 1000
  mode: max_product
  next_action: taken
  rho_schedule: constant
  rho_end: 0.0
  rho_decay_episodes: 500
  shape_at: collection
  gamma: null
  normalize: none
  q_floor: env_min
  truncated: offer
similarity:
  name: raw
  sigma:
  - 0.48
  - 0.6
  - 0.0419
  - 0.7
  bandwidth: null
  refresh_every: null
  bandwidth_scale: 1.0
train:
  episodes: 500
  frames: null
  checkpoint_every: 20000
  compact: true
logging:
  tensorboard: false
  progress: false
  progress_non_tty: false
  log_every: 1000
seed: 0
population: 30
device: cpu
threads: 1
demos: null
resume: true
overwrite: false
objective: null
