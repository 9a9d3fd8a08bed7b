# qfunction=tile on env=mountaincar (selected by conf/config.yaml's `env_qfunction: ${env}_${qfunction}`):
# Sutton & Barto (2018, sec. 10.1)'s 8 tilings of 8 x 8 over (position, velocity), asymmetric
# offsets: 8 active tiles, 648 features (8 x 9 x 9), 233 KB of weights at population 30.
# Their agent settings (alpha 0.5/8 per tile, epsilon 0, gamma 1): +experiment=mountaincar_tile.
layout: grid
n_tilings: 8
bins: 8
