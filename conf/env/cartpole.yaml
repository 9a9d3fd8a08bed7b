# gymnasium CartPole physics, one copy per population member (introspective_dqn/envs/cartpole.py).
# max_steps: time limit (truncation, bootstrapped). 1000 > the paper's 450-700-step demos.
defaults:
  - cartpole_schema
  - _self_
name: cartpole
max_steps: 1000
# Box mapped by the tile coder (x, x_dot, theta, theta_dot); outside values are clipped.
tile_low: [-2.4, -3.0, -0.2095, -3.5]
tile_high: [2.4, 3.0, 0.2095, 3.5]
# Default per-dimension std of the raw-state Gaussian similarity (eq. 1): one tile width.
sigma: [0.48, 0.6, 0.0419, 0.7]
# Pay the summed reward every K steps of an episode and at its end (0: off; envs/delay.py).
reward_delay: 0
