# @package _global_
# Ablation: the potential of eq. 4. max_product = rho * max_i g(s, s_i) q_i over the queue entries
# with the same action (eq. 4 as printed); nearest = rho * g(s, s_j) q_j of the most similar entry
# s_j (sec. 3.2's wording). shaping.mode in conf/shaping/introspective.yaml.
#
#   python -m introspective_dqn.train -m +experiment=ablation_potential
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping.mode=max_product
#
# CartPole, paper settings, 1000 episodes and 30 seeds (population=30) from
# base/paper_cartpole.yaml; the sweep runs conditions, never seeds (to split seeds:
# population=10 'seed=range(0,30,10)'). For the Q(lambda) reference add a paper_cartpole_fig1 run.
# Cost: 2 introspective jobs, ~15-20 min each on one core (as paper_cartpole_fig1's).
defaults:
  - base/paper_cartpole
  - override /shaping: introspective
  - _self_

hydra:
  sweeper:
    params:
      shaping.mode: max_product,nearest
