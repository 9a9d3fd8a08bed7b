# gymnasium MountainCar-v0, one car per population member (introspective_dqn/envs/classic.py):
# -1 a step until the car reaches position 0.5; 200-step cap (truncation, bootstrapped).
# Sutton & Barto's tile setting (8 tilings of 8 x 8, alpha 0.5/8, epsilon 0): +experiment=mountaincar_tile
defaults:
  - mountaincar_schema
  - _self_
name: mountaincar
max_steps: 200
# Box mapped by the tile coder (position, velocity): the observation space; outside values are clipped.
tile_low: [-1.2, -0.07]
tile_high: [0.6, 0.07]
# Default per-dimension std of the raw-state Gaussian similarity (eq. 1): a tenth of each range.
sigma: [0.18, 0.014]
# Pay the summed reward every K steps of an episode and at its end (0: off; envs/delay.py).
reward_delay: 0
