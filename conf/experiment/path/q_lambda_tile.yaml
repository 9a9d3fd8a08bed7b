# @package _global_
# Learner path + similarity "q_lambda_tile": tile-coded Watkins Q(lambda), tile-code overlap similarity
# (agent=q_lambda, qfunction=tile, similarity=tile). Chosen by ablation_similarity's sweep as
# experiment/path=q_lambda_tile; its defaults list puts it after the preset's own keys, so it wins.
defaults:
  - override /agent: q_lambda
  - override /qfunction: tile
  - override /similarity: tile
