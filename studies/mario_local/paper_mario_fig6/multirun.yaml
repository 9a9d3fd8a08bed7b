hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: studies/mario_local/paper_mario_fig6
    subdir: ${hydra.job.num}
  launcher:
    _target_: hydra_plugins.introspective_population_launcher.population_launcher.PopulationLauncher
    n_workers: null
    n_jobs: null
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      experiment/condition: plain,rlfd,introspective
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra/launcher=population
    - hydra.sweep.dir=studies/mario_local/paper_mario_fig6
    - hydra.mode=MULTIRUN
    task:
    - +experiment=paper_mario_fig6
    - population=10
    - seed=0
    - train.episodes=300
    - env.max_steps=500
    - train.checkpoint_every=5000
    - experiment/condition=rlfd,introspective
  job:
    name: train
    chdir: false
    override_dirname: +experiment=paper_mario_fig6,env.max_steps=500,experiment/condition=rlfd,introspective,population=10,seed=0,train.checkpoint_every=5000,train.episodes=300
    id: ???
    num: ???
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/main/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: paper_mario_fig6
      experiment/condition: introspective
      similarity: raw
      shaping: introspective
      qfunction: tile
      agent: q_lambda_mario
      env: mario
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: population
      hydra/output: default
  verbose: false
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
agent:
  name: q_lambda
  gamma: 0.9
  lam: 0.5
  alpha: 0.001
  normalize_alpha: false
  epsilon: 0.05
  trace_threshold: 0.0001
  max_trace_len: 64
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
similarity:
  name: raw
  sigma: null
  bandwidth: null
  refresh_every: null
  bandwidth_scale: 1.0
train:
  episodes: 300
  frames: null
  checkpoint_every: 5000
logging:
  tensorboard: true
  progress: false
  progress_non_tty: false
  log_every: 1000
seed: 0
population: 10
device: cpu
threads: 1
demos: ${hydra:runtime.config_sources.1.path}/../data/demos/mario_1-1_20.npz
resume: true
overwrite: false
objective: null
