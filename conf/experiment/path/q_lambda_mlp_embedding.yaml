# @package _global_
# Learner path + similarity "q_lambda_mlp_embedding": neural Watkins Q(lambda) (MLP), Gaussian on the Q-network's embedding
# (agent=q_lambda, qfunction=mlp, similarity=embedding). Chosen by ablation_similarity's sweep as
# experiment/path=q_lambda_mlp_embedding; its defaults list puts it after the preset's own keys, so it wins.
defaults:
  - override /agent: q_lambda
  - override /qfunction: mlp
  - override /similarity: embedding
