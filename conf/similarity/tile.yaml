# Fraction of tilings in which two states share a tile (the tile coder of qfunction=tile).
defaults:
  - similarity_schema
  - _self_
name: tile
