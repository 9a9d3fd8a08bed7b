# Gaussian similarity on the raw observation (eq. 1), Sigma = diag(sigma^2).
defaults:
  - similarity_schema
  - _self_
name: raw
sigma: null
