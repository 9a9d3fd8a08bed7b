# Super Mario Bros (NES) with the paper's 27 features and 12 actions (introspective_dqn/envs/mario.py,
# docs/mario.md). One emulator per population member.
defaults:
  - mario_schema
  - _self_
name: mario
world: 1
stage: 1
frame_skip: 4
max_steps: 2000
vector_mode: sync
sigma: [0.5]
# Pay the summed reward every K steps of an episode and at its end (0: off; envs/delay.py).
reward_delay: 0
# Points per event (Mario AI SystemOfValues); override e.g. env.reward.death=-200
reward:
  distance: 1.0
  win: 1024.0
  mode: 32.0
  coin: 16.0
  kill: 42.0
  kill_by_fire: 4.0
  kill_by_shell: 17.0
  kill_by_stomp: 12.0
  mushroom: 58.0
  fire_flower: 64.0
  time_left: 8.0
  hurt: -32.0
  death: -128.0
  score: 0.0
