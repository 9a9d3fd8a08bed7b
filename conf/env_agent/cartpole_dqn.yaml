# @package _global_
# agent=dqn on env=cartpole (selected by conf/config.yaml's `env_agent: ${env}_${agent}`):
# CartPole-v1's own 500-step time limit (CleanRL's setting). The other envs keep their own
# caps under agent=dqn (MountainCar-v0 200, Acrobot-v1 500: conf/env/).
env:
  max_steps: 500
