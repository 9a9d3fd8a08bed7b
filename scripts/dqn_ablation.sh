#!/usr/bin/env bash
# Introspective DQN ablations (issue 14, item 4): 10 members (seeds SEED..SEED+9) per condition,
# 100k env steps each, on the stacked learner (agent.learner=stacked: one process per condition,
# the rho variants batched into one population by hydra/launcher=population).
#   scripts/dqn_ablation.sh OUT SEED [lane]   (lane: a | b | both; rerunning resumes from checkpoints)
set -euo pipefail
OUT=${1:?out dir}; SEED=${2:?first seed}; LANE=${3:-both}
PY=${PYTHON:-.venv/bin/python}
BASE=(+experiment=dqn_cartpole_v1 agent.learner=stacked population=10 seed=$SEED train.checkpoint_every=20000)
one() { local name=$1; shift; $PY -m introspective_dqn.train "${BASE[@]}" "$@" hydra.run.dir=$OUT/$name; }
lane_a() {
  $PY -m introspective_dqn.train -m hydra/launcher=population hydra.launcher.n_workers=1 "${BASE[@]}" \
      shaping=introspective similarity=raw shaping.rho=0.2,0.05,0.01 hydra.sweep.dir=$OUT/rho
  one rho_decay shaping=introspective similarity=raw shaping.rho_schedule=linear shaping.rho_end=0.0 \
      shaping.rho_decay_episodes=100
}
lane_b() {
  one none shaping=none
  one sample shaping=introspective similarity=raw shaping.shape_at=sample
  one embedding shaping=introspective similarity=embedding
}
case $LANE in
  a) lane_a ;;
  b) lane_b ;;
  both) lane_a & lane_b & wait ;;
esac
