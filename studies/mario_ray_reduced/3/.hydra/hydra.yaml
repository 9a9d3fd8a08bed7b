hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: studies/mario_ray_reduced
    subdir: ${hydra.job.num}
  launcher:
    _target_: hydra_plugins.introspective_population_launcher.population_launcher.PopulationLauncher
    engine: ray
    n_workers: null
    n_jobs: null
    max_members: 1
    ray:
      init:
        address: 192.0.2.2:33273
      remote:
        num_cpus: 1
        max_retries: 3
    submitit:
      cluster: null
      folder: ${hydra.sweep.dir}/.submitit/%j
      timeout_min: 1440
      cpus_per_task: 1
      mem_gb: null
      partition: null
      array_parallelism: 256
      max_num_timeout: 3
      signal_delay_s: 120
      additional_parameters: {}
      setup: []
      poll_s: 1.0
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      experiment/condition: plain,introspective_rho0.2,introspective_rho1.0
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
    - hydra.launcher.engine=ray
    - hydra.launcher.ray.init.address=192.0.2.2:33273
    - hydra.launcher.max_members=1
    - hydra.sweep.dir=studies/mario_ray_reduced
    - hydra.mode=MULTIRUN
    task:
    - experiment/condition=introspective_rho0.2
    - +experiment=paper_mario_fig5
    - population=1
    - seed=0
    - train.episodes=20
    - env.max_steps=500
    - train.checkpoint_every=2000
    - logging.progress=False
  job:
    name: train
    chdir: false
    override_dirname: +experiment=paper_mario_fig5,env.max_steps=500,experiment/condition=introspective_rho0.2,logging.progress=False,population=1,seed=0,train.checkpoint_every=2000,train.episodes=20
    id: '3'
    num: 3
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
    output_dir: /work/main/studies/mario_ray_reduced/3
    choices:
      experiment: paper_mario_fig5
      experiment/condition: introspective_rho0.2
      similarity: raw
      shaping: introspective
      qfunction: tile
      agent: q_lambda_mario
      env: mario
      env_qfunction@qfunction: mario_tile
      env_agent: mario_q_lambda_mario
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
