# @package _global_
# Paper Fig. 5 (sec. 4.2): Super Mario, Q(lambda) vs introspective RL (no demonstrations) at two
# values of rho.
#
#   python -m introspective_dqn.train -m +experiment=paper_mario_fig5     # cluster: see below
#   python -m introspective_dqn.analyze SWEEP_DIR --ignore experiment \
#       --baseline experiment/condition=plain
#
# The paper does not name its two rho values. We use 0.2 (its CartPole value) and 1.0 (RLfD's
# scale): conf/experiment/condition/introspective_rho{0.2,1.0}.yaml. Each condition is one
# config, so the baseline is not run once per rho.
# Paper settings, 2000 episodes and 30 seeds (population=30) from base/paper_mario.yaml.
# Cost at paper scale: 3 conditions x 30 seeds x 2000 episodes x ~250 steps = 45M agent steps,
# ~66 core-hours at 190 steps/s per core (up to 8x that if episodes run to max_steps=2000). Run it
# on a cluster: docs/experiments.md, e.g.
#   python -m introspective_dqn.train -m +experiment=paper_mario_fig5 hydra/launcher=submitit_slurm \
#     population=2 'seed=range(0,30,2)' hydra.launcher.partition=PART \
#     hydra.launcher.cpus_per_task=1 hydra.launcher.timeout_min=720
# Locally: paper_mario_fig5_local.
defaults:
  - base/paper_mario
  - _self_
  - /experiment/condition: introspective_rho0.2

hydra:
  sweeper:
    params:
      experiment/condition: plain,introspective_rho0.2,introspective_rho1.0
