env:
  name: cartpole
  max_steps: 1000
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
agent:
  name: q_lambda
  gamma: 1.0
  lam: 0.25
  alpha: 0.5
  normalize_alpha: true
  epsilon: 0.05
  trace_threshold: 0.0001
  max_trace_len: 64
qfunction:
  name: tile
  n_tilings: 16
  bins: 10
  hash_size: null
  layout: grid
  init: 100.0
shaping:
  name: rlfd
  rho: 100.0
  capacity: 1000
  mode: max_product
  next_action: taken
  rho_schedule: constant
  rho_end: 0.0
  rho_decay_episodes: 500
  shape_at: collection
  gamma: null
  normalize: none
similarity:
  name: raw
  sigma: null
  bandwidth: null
  refresh_every: null
  bandwidth_scale: 1.0
train:
  episodes: 1000
  frames: null
  checkpoint_every: 50000
logging:
  tensorboard: true
  progress: false
  progress_non_tty: false
  log_every: 1000
seed: 0
population: 30
device: cpu
threads: 1
demos: ${hydra:runtime.config_sources.1.path}/../data/demos/cartpole_10.npz
resume: true
overwrite: false
objective: null
