env:
  name: mountaincar
  max_steps: 200
  tile_low:
  - -1.2
  - -0.07
  tile_high:
  - 0.6
  - 0.07
  sigma:
  - 0.18
  - 0.014
  reward_delay: 0
agent:
  name: dqn
  gamma: 0.98
  lr: 0.004
  buffer_size: 10000
  batch_size: 128
  learning_starts: 1000
  train_frequency: 16
  gradient_steps: 8
  target_update: 600
  tau: 1.0
  double_dqn: false
  eps_start: 1.0
  eps_end: 0.07
  exploration_fraction: 0.2
  estimator: td0
  lmbda: 0.9
  slice_len: 8
  total_frames: 50000
  max_grad_norm: 10.0
  learner: stacked
  sil_weight: 0.0
qfunction:
  name: mlp
  hidden:
  - 256
  - 256
  alpha: 0.001
  optimizer: adam
shaping:
  name: none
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
  episodes: null
  frames: 120000
  checkpoint_every: 20000
  compact: true
logging:
  tensorboard: false
  progress: false
  progress_non_tty: false
  log_every: 1000
seed: 1000
population: 5
device: cpu
threads: 1
demos: null
resume: true
overwrite: false
objective: null
