env:
  name: acrobot
  max_steps: 500
  tile_low:
  - -1.0
  - -1.0
  - -1.0
  - -1.0
  - -12.566370614359172
  - -28.274333882308138
  tile_high:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 12.566370614359172
  - 28.274333882308138
  sigma:
  - 0.2
  - 0.2
  - 0.2
  - 0.2
  - 2.5132741228718345
  - 5.654866776461628
  reward_delay: 0
agent:
  name: q_lambda
  gamma: 1.0
  lam: 0.9
  alpha: 0.2
  normalize_alpha: true
  epsilon: 0.0
  trace_threshold: 0.0001
  max_trace_len: 64
  backend: auto
  sil_weight: 0.05
qfunction:
  name: tile
  n_tilings: 8
  bins: 10
  hash_size: null
  layout: pairs
  init: 0.0
shaping:
  name: none
  rho: 0.2
  capacity: 1000
  mode: nearest
  next_action: taken
  rho_schedule: constant
  rho_end: 0.0
  rho_decay_episodes: 500
  shape_at: collection
  gamma: null
  normalize: none
  q_floor: none
  truncated: drop
similarity:
  name: raw
  sigma:
  - 0.2
  - 0.2
  - 0.2
  - 0.2
  - 2.5132741228718345
  - 5.654866776461628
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
