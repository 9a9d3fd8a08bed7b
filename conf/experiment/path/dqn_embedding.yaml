# @package _global_
# Learner path + similarity "dqn_embedding": DQN (MLP), Gaussian on the Q-network's embedding
# (agent=dqn, qfunction=mlp, similarity=embedding). Chosen by ablation_similarity's sweep as
# experiment/path=dqn_embedding; its defaults list puts it after the preset's own keys, so it wins.
defaults:
  - override /agent: dqn
  - override /qfunction: mlp
  - override /similarity: embedding
