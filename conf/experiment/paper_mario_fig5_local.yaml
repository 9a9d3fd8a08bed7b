# @package _global_
# paper_mario_fig5 reduced to run on a 2-core workstation: 2 seeds (population=2, seeds 0 and 1),
# 50 episodes, episodes cut at 500 agent steps. The same 3 conditions, 2 joblib workers.
#
#   python -m introspective_dqn.train -m +experiment=paper_mario_fig5_local
#
# Expected wall time: Mario runs ~190 agent steps/s per core. A job is 2 x 50 episodes of
# ~40-200 steps early in learning, i.e. ~5k-20k agent steps = 0.5-2 min, at most
# 2 x 50 x 500 = 50k steps = 4.5 min; 3 jobs on 2 workers take 2 rounds: ~2-4 min in all, at
# most ~9 min (slower when the cores are shared: 50-130 steps/s seen under load). A smoke test of the pipeline, not a result: 2 seeds cannot pass a t-test.
defaults:
  - paper_mario_fig5
  - _self_

population: 2
train:
  episodes: 50
env:
  max_steps: 500
