# @package _global_
# Introspective DQN vs DQN on CartPole-v1 (500-step time limit: env.max_steps=500), 100k env steps
# per seed. Reference: CleanRL's DQN reaches an episodic return of 301 +- 52 at 100k steps.
#
#   python -m introspective_dqn.train -m +experiment=dqn_cartpole_v1
#   python -m introspective_dqn.analyze multirun/DATE/TIME --baseline shaping=none --x env_steps
#
# DQN settings: conf/agent/dqn.yaml and conf/qfunction/mlp.yaml (CleanRL's). Introspective
# shaping: conf/shaping/introspective.yaml (rho 0.2), raw-state similarity. train.episodes is
# null so that the step budget alone ends the run.
# Seeds: agent=dqn trains one member per process (population=1), so the seeds are jobs:
# seed=range(0,30) x 2 conditions = 60 jobs on 2 joblib workers. Cost: a DQN job ran at ~250
# env steps/s on this (loaded) machine, so 100k steps is ~7 min: ~3.5 h for the 60 jobs on 2 cores. (With a population-batched path
# the seeds would come from population instead; never combine population > 1 with a seed sweep.)
defaults:
  - override /env: cartpole
  - override /agent: dqn
  - override /qfunction: mlp
  - override /shaping: introspective
  - override /similarity: raw
  - override /hydra/launcher: joblib2
  - _self_

env:
  max_steps: 500
train:
  episodes: null
  frames: 100000
seed: 0
population: 1
demos: null
logging:
  progress: false

hydra:
  sweeper:
    params:
      shaping: none,introspective
      seed: range(0,30)
