# @package _global_
# Paper Fig. 2 (sec. 4.1): CartPole, Q(lambda) and introspective RL for lambda in
# {0.25, 0.4, 0.5, 0.8}.
#
#   python -m introspective_dqn.train -m +experiment=paper_cartpole_fig2
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping=none,agent.lam=0.25
#
# Compare each introspective curve with Q(lambda) at the same lambda: run analyze once per
# lambda with --baseline shaping=none,agent.lam=L (or on the job folders of that lambda).
# Paper settings, 1000 episodes and 30 seeds (population=30) from base/paper_cartpole.yaml; the
# sweep runs conditions, never seeds (to split seeds: population=10 'seed=range(0,30,10)').
# Cost: 8 jobs on 2 joblib workers; each job 3-25 min on one core (paper_cartpole_fig1's are
# 3.5 and 15.4 min at lambda = 0.25; longer traces at higher lambda cost more per step).
defaults:
  - base/paper_cartpole
  - override /shaping: introspective
  - _self_

hydra:
  sweeper:
    params:
      shaping: none,introspective
      agent.lam: 0.25,0.4,0.5,0.8
