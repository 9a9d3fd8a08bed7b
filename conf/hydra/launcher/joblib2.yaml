# hydra-joblib-launcher with 2 worker processes (loky): the local default of every
# conf/experiment preset. Override with hydra/launcher=submitit_slurm|submitit_local|ray.
defaults:
  - joblib
  - _self_
n_jobs: 2
