# qfunction=tile on env=acrobot (selected by conf/config.yaml's `env_qfunction: ${env}_${qfunction}`).
# The 6-D observation's full grid of 10 bins (16 x 11^6 cells) is 340 MB of weights a member, so:
# 8 2-D 10 x 10 tilings per variable pair (15 pairs): 120 active tiles, 14520 features,
# 5.2 MB of weights at population 30 (3 actions, float32). docs/deviations.md, "Sparse-reward envs".
layout: pairs
n_tilings: 8
bins: 10
