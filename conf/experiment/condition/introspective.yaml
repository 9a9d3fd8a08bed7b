# @package _global_
# Condition "introspective": introspective shaping (eq. 4) with conf/shaping/introspective.yaml's
# rho; the preset's demos= (if any) seed the queue (paper sec. 3.3).
defaults:
  - override /shaping: introspective
