# @package _global_
# Learner path + similarity "dqn_raw": DQN (MLP), Gaussian on the raw state
# (agent=dqn, qfunction=mlp, similarity=raw). Chosen by ablation_similarity's sweep as
# experiment/path=dqn_raw; its defaults list puts it after the preset's own keys, so it wins.
defaults:
  - override /agent: dqn
  - override /qfunction: mlp
  - override /similarity: raw
