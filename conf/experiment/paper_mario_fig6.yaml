# @package _global_
# Paper Fig. 6 (sec. 4.2): Super Mario, Q(lambda) vs RLfD with 20 demonstrations vs introspective
# RL whose queue the same 20 demonstrations seed.
#
#   python -m introspective_dqn.train -m +experiment=paper_mario_fig6     # cluster: see below
#   python -m introspective_dqn.analyze SWEEP_DIR --ignore experiment \
#       --baseline experiment/condition=plain
#
# demos: data/demos/mario_1-1_20.npz (20 episodes scoring 525-637, docs/mario.md; the paper's were
# human, 400-650), located from the config directory so it works from any working directory.
# Conditions (conf/experiment/condition/): plain (no shaping, no demos), rlfd (rho 100,
# sigma 0.5), introspective (rho 0.2, conf/shaping/introspective.yaml) + the demos.
# Paper settings, 2000 episodes and 30 seeds (population=30) from base/paper_mario.yaml.
# Cost at paper scale: like paper_mario_fig5, ~66 core-hours (3 x 30 x 2000 x ~250 steps at 190
# steps/s per core). Cluster:
#   python -m introspective_dqn.train -m +experiment=paper_mario_fig6 hydra/launcher=submitit_slurm \
#     population=2 'seed=range(0,30,2)' hydra.launcher.partition=PART \
#     hydra.launcher.cpus_per_task=1 hydra.launcher.timeout_min=720
# Locally: paper_mario_fig6_local.
defaults:
  - base/paper_mario
  - _self_
  - /experiment/condition: introspective

demos: ${hydra:runtime.config_sources.1.path}/../data/demos/mario_1-1_20.npz

hydra:
  sweeper:
    params:
      experiment/condition: plain,rlfd,introspective
