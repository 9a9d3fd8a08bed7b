# @package _global_
# Ablation: the priority queue's capacity qs (Alg. 2; the paper gives none, docs/deviations.md
# explains our default of 1000). Introspective RL on CartPole.
#
#   python -m introspective_dqn.train -m +experiment=ablation_capacity
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping.capacity=1000
#
# A step's potential reads the whole queue, so a job's cost grows with the capacity (the 10000
# job is several times slower than the 100 one).
# Paper settings, 1000 episodes and 30 seeds (population=30) from base/paper_cartpole.yaml; the
# sweep runs conditions, never seeds (to split seeds: population=10 'seed=range(0,30,10)').
# Cost: 5 jobs on 2 joblib workers; Φ's cost grows about linearly with the capacity
# (benchmarks/bench_potential.py), so the 10k-entry jobs take several times the 1k ones (~15-20 min).
defaults:
  - base/paper_cartpole
  - override /shaping: introspective
  - _self_

hydra:
  sweeper:
    params:
      shaping.capacity: 100,300,1000,3000,10000
