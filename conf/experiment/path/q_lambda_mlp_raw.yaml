# @package _global_
# Learner path + similarity "q_lambda_mlp_raw": neural Watkins Q(lambda) (MLP), Gaussian on the raw state
# (agent=q_lambda, qfunction=mlp, similarity=raw). Chosen by ablation_similarity's sweep as
# experiment/path=q_lambda_mlp_raw; its defaults list puts it after the preset's own keys, so it wins.
defaults:
  - override /agent: q_lambda
  - override /qfunction: mlp
  - override /similarity: raw
