# RLfD (Brys et al. 2015): static potential Phi(s,a) = rho * max_{(s^d, a)} g(s, s^d) over the
# demonstrations alone (eq. 2). Needs demos=PATH.
defaults:
  - shaping_schema
  - _self_
name: rlfd
rho: 1.0
