# Tile-coded linear Q: 16 tilings x 10 bins per dimension, asymmetric offsets.
defaults:
  - tile_schema
  - _self_
name: tile
n_tilings: 16
bins: 10
hash_size: null
