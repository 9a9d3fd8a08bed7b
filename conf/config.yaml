# introspective-dqn: top-level config. One group per module; see introspective_dqn/config.py
# for the typed schemas (unknown keys and out-of-range values fail at once).
defaults:
  - config_schema
  - env: cartpole
  - agent: q_lambda
  - qfunction: tile
  - shaping: none
  - similarity: raw
  - optional env_agent: ${env}_${agent}                 # e.g. CartPole-v1's 500-step cap under agent=dqn
  - optional env_qfunction@qfunction: ${env}_${qfunction}  # an env's own tile layout (conf/env_qfunction/)
  - _self_

seed: 0
population: 1
device: cpu
threads: 1
demos: null
resume: true        # continue from checkpoint.pt in hydra.run.dir if present
overwrite: false    # with resume=false, allow reusing a run dir that holds a run
objective: null     # summary key returned to sweepers (e.g. mean_last100_return for Optuna)

train:
  episodes: 200
  frames: null
  checkpoint_every: null   # env steps per member between checkpoints (null: on signal/end only)
  compact: true            # tile Q(lambda): rebuild the batch for the members still training (same rows)

logging:
  tensorboard: true
  progress: true            # a progress bar on a terminal (at most twice a second)
  progress_non_tty: false   # also in a non-TTY log (a file, a batch job)
  log_every: 1000

hydra:
  job:
    name: train     # the entry point's name (the Hydra main lives in introspective_dqn/cli.py)
    chdir: false
