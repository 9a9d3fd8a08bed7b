# @package _global_
# Ablation: decaying rho, the paper's future work (sec. 5): let the shaping fade once the agent's
# own experience is good. shaping.rho_schedule over a member's episodes e:
#   constant:    rho
#   linear:      rho + (rho_end - rho) * min(1, e / rho_decay_episodes)
#   exponential: rho_end + (rho - rho_end) * exp(-e / rho_decay_episodes)
# from rho = 0.2 to rho_end = 0 over rho_decay_episodes = 500 (half the run).
#
#   python -m introspective_dqn.train -m +experiment=ablation_rho_schedule
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping.rho_schedule=constant
#
# CartPole, paper settings, 1000 episodes and 30 seeds (population=30) from
# base/paper_cartpole.yaml; the sweep runs conditions, never seeds (to split seeds:
# population=10 'seed=range(0,30,10)').
# Cost: 3 introspective jobs on 2 joblib workers, ~15-20 min each (as paper_cartpole_fig1's).
defaults:
  - base/paper_cartpole
  - override /shaping: introspective
  - _self_

shaping:
  rho_end: 0.0
  rho_decay_episodes: 500

hydra:
  sweeper:
    params:
      shaping.rho_schedule: constant,linear,exponential
