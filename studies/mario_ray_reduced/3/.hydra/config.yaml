env:
  name: mario
  world: 1
  stage: 1
  frame_skip: 4
  max_steps: 500
  vector_mode: sync
  reward:
    distance: 1.0
    win: 1024.0
    mode: 32.0
    coin: 16.0
    kill: 42.0
    kill_by_fire: 4.0
    kill_by_shell: 17.0
    kill_by_stomp: 12.0
    mushroom: 58.0
    fire_flower: 64.0
    time_left: 8.0
    hurt: -32.0
    death: -128.0
    score: 0.0
  sigma:
  - 0.5
  reward_delay: 0
agent:
  name: q_lambda
  gamma: 0.9
  lam: 0.5
  alpha: 0.001
  normalize_alpha: false
  epsilon: 0.05
  trace_threshold: 0.0001
  max_trace_len: 64
  backend: auto
  sil_weight: 0.0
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
  q_floor: none
  truncated: offer
similarity:
  name: raw
  sigma: null
  bandwidth: null
  refresh_every: null
  bandwidth_scale: 1.0
train:
  episodes: 20
  frames: null
  checkpoint_every: 2000
  compact: true
logging:
  tensorboard: true
  progress: false
  progress_non_tty: false
  log_every: 1000
seed: 0
population: 1
device: cpu
threads: 1
demos: null
resume: true
overwrite: false
objective: null
