# @package _global_
# Learner path + similarity "q_lambda_raw": tile-coded Watkins Q(lambda), Gaussian on the raw state (eq. 1)
# (agent=q_lambda, qfunction=tile, similarity=raw). Chosen by ablation_similarity's sweep as
# experiment/path=q_lambda_raw; its defaults list puts it after the preset's own keys, so it wins.
defaults:
  - override /agent: q_lambda
  - override /qfunction: tile
  - override /similarity: raw
