# @package _global_
# Condition "rlfd": Brys et al. 2015 static shaping from the preset's demos= file (eq. 2),
# with conf/shaping/rlfd.yaml's rho.
defaults:
  - override /shaping: rlfd
