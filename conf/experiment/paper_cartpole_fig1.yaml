# @package _global_
# Paper Fig. 1 (sec. 4.1): CartPole, Q(lambda) vs introspective RL without demonstrations.
#
#   python -m introspective_dqn.train -m +experiment=paper_cartpole_fig1
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping=none
#
# Without -m: one job, the introspective condition. Paper settings, 1000 episodes and 30 seeds
# (population=30, seeds 0..29) come from base/paper_cartpole.yaml; the sweep runs the conditions,
# never the seeds (to split seeds: population=10 'seed=range(0,30,10)').
# Cost (measured, one core each on this 2-core machine while it was shared): Q(lambda) 3.5 min
# (3.6M agent steps), introspective 15.4 min (5.5M); so ~16 min on the 2 joblib workers.
defaults:
  - base/paper_cartpole
  - override /shaping: introspective
  - _self_

hydra:
  sweeper:
    params:
      shaping: none,introspective
