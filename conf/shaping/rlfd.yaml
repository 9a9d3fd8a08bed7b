# RLfD (Brys et al. 2015): static potential Phi(s,a) = rho * max_{(s^d, a)} g(s, s^d) over the
# demonstrations alone (eq. 2). Needs demos=PATH.
# rho: eq. 2 has no scale (g is in [0, 1]). On CartPole rho = 1 had no measurable effect
# (500 episodes x 10 seeds: final length 111 vs 130 for plain Q(lambda)); rho = 100 puts the
# potential's peak in the range of the introspective one seeded by the same demos
# (0.2 * max q ~ 0.2 * 689 ~ 138) and gives RLfD the jump-start the paper reports (818 vs 130).
# See docs/deviations.md.
defaults:
  - shaping_schema
  - _self_
name: rlfd
rho: 100.0
