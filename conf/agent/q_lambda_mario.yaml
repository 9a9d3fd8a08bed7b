# Watkins Q(lambda) with the paper's Super Mario settings (sec. 4.2, from Brys 2016):
# alpha = 0.001 per active weight, gamma = 0.9, epsilon = 0.05, lambda = 0.5.
defaults:
  - q_lambda_schema
  - _self_
name: q_lambda
gamma: 0.9
lam: 0.5
alpha: 0.001
normalize_alpha: false
epsilon: 0.05
trace_threshold: 1.0e-4
max_trace_len: 64
