# Introspective RL (paper sec. 3): the agent's own best (s, a, q) in a priority queue define
# a dynamic potential Phi(s,a) = rho * max_{(s_i, a)} g(s, s_i) q_i (eq. 4), F = gamma Phi' - Phi.
defaults:
  - shaping_schema
  - _self_
name: introspective
rho: 0.2            # paper CartPole
capacity: 1000      # qs: the paper gives none; see docs/deviations.md
mode: max_product   # eq. 4 as printed; `nearest` is the sec. 3.2 text reading
q_floor: none       # none (eq. 4) | queue_min | env_min: q measured from a floor (negative returns)
