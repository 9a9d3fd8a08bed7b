# @package _global_
# Paper Fig. 3 (sec. 4.1): CartPole, Q(lambda) vs RLfD with 10 demonstrations vs introspective
# RL whose queue the same 10 demonstrations seed (sec. 3.3).
#
#   python -m introspective_dqn.train -m +experiment=paper_cartpole_fig3
#   python -m introspective_dqn.analyze multirun/DATE/TIME --ignore experiment \
#       --baseline experiment/condition=plain
#
# The conditions differ in two keys (shaping and demos), which a cartesian sweep cannot pair, so
# the sweep runs the condition configs of conf/experiment/condition/ (plain: no shaping and no
# demos; rlfd; introspective), chosen as experiment/condition=NAME; the defaults list puts the
# condition after this preset's own keys, so it wins. One condition:
# -m +experiment=paper_cartpole_fig3 experiment/condition=rlfd. Without -m: one job, the default
# condition (introspective with the demos).
#
# demos: data/demos/cartpole_10.npz (docs/demo-format.md), located from the config directory
# (hydra.runtime.config_sources[1] is the app's conf/, a sibling of data/), so the path works
# from any working directory and inside every launcher's workers.
# rho: introspective 0.2 (the paper's), RLfD 100, from conf/shaping/{introspective,rlfd}.yaml.
# Paper settings, 1000 episodes and 30 seeds (population=30) from base/paper_cartpole.yaml; the
# sweep runs conditions, never seeds (to split seeds: population=10 'seed=range(0,30,10)').
# Cost (measured, one core each, shared machine): plain 3.7 min (3.6M agent steps), RLfD 18.1 min
# (20.6M), introspective 21.9 min (23.7M): ~26 min on the 2 joblib workers.
defaults:
  - base/paper_cartpole
  - _self_
  - /experiment/condition: introspective

demos: ${hydra:runtime.config_sources.1.path}/../data/demos/cartpole_10.npz

hydra:
  sweeper:
    params:
      experiment/condition: plain,rlfd,introspective
