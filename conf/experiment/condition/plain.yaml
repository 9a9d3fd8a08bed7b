# @package _global_
# Condition "plain": the unshaped baseline (Q(lambda), or DQN on the DQN path) without
# demonstrations, whatever the preset set. Chosen by a preset's sweep as
# experiment/condition=plain; the preset's defaults list (`- /experiment/condition: NAME` after
# `_self_`) puts it after the preset's own keys, so it wins.
defaults:
  - override /shaping: none
demos: null
