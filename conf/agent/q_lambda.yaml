# Watkins Q(lambda), replacing traces, online (Alg. 1 line 13). Paper CartPole settings (sec. 4.1).
defaults:
  - q_lambda_schema
  - _self_
name: q_lambda
gamma: 1.0
lam: 0.25
alpha: 0.0625        # 1/16: step size of Q(s,a), spread over the active tiles (docs/deviations.md)
normalize_alpha: true
epsilon: 0.05
trace_threshold: 1.0e-4
max_trace_len: 64
sil_weight: 0.0      # self-imitation from the queue (Oh et al. 2018): alpha * sil_weight * max(R - Q, 0); 0 = off
