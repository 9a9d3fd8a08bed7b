# @package _global_
# Condition "introspective_rho1.0": introspective shaping with rho = 1.0 (five times the
# CartPole value). Used by paper_mario_fig5*.
defaults:
  - override /shaping: introspective
shaping:
  rho: 1.0
