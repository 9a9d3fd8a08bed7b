# Gaussian on the Q-network's penultimate activations h(s) (qfunction=mlp). Queue entries'
# embeddings are cached and recomputed at each target sync (or every refresh_every updates).
defaults:
  - similarity_schema
  - _self_
name: embedding
bandwidth: null      # null: median heuristic (median pairwise embedding distance), per refresh
refresh_every: null  # null: at each target-network sync
