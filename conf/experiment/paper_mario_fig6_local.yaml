# @package _global_
# paper_mario_fig6 reduced for a 2-core workstation: 2 seeds, 50 episodes of at most 500 steps,
# the same 3 conditions on 2 joblib workers.
#
#   python -m introspective_dqn.train -m +experiment=paper_mario_fig6_local
#
# Expected wall time (Mario ~190 agent steps/s per core): 5k-20k agent steps per job early in
# learning (0.5-2 min), at most 50k (4.5 min); 3 jobs in 2 rounds: ~2-4 min, at most ~9 min.
# A smoke test of the pipeline, not a result.
defaults:
  - paper_mario_fig6
  - _self_

population: 2
train:
  episodes: 50
env:
  max_steps: 500
