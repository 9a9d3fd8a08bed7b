# @package _global_
# Condition "introspective_rho0.2": introspective shaping with rho = 0.2 (the paper's CartPole
# value). Used by paper_mario_fig5*: the paper shows two rho values for Mario without naming them.
defaults:
  - override /shaping: introspective
shaping:
  rho: 0.2
