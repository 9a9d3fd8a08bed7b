#!/usr/bin/env bash
# The sparse- and delayed-reward study (docs/experiments.md, "Sparse and delayed rewards").
#   scripts/sparse_study.sh OUT PHASE ENV
# PHASE: calibrate (Φ readings x rho, calibration seeds 1000-1009, 300 episodes)
#        sil       (agent.sil_weight on calibration seeds)
#        test      (test seeds 0-29, 500 episodes: baseline, introspective, SIL, both; the settings
#                   come from the pre-registered choice in studies/sparse/choice_ENV.env)
# ENV: mountaincar | acrobot (both with shaping.truncated=drop) | cartpole_delay (CartPole-v1's
#      500-step cap, rewards paid every 25 steps)
# Every job checkpoints; rerunning the same command resumes (hydra/launcher=population).
set -euo pipefail
OUT=${1:?out dir}; PHASE=${2:?phase}; ENV=${3:?env}
PY=${PYTHON:-.venv/bin/python}
TRAIN=($PY -m introspective_dqn.train -m hydra/launcher=population
       logging.tensorboard=false logging.progress=false train.checkpoint_every=20000)
case $ENV in
  mountaincar) BASE=(+experiment=mountaincar_tile shaping.truncated=drop); SIG1='[0.18,0.014]' ;;
  acrobot) BASE=(+experiment=acrobot_tile shaping.truncated=drop)
    SIG1='[0.2,0.2,0.2,0.2,2.5132741228718345,5.654866776461628]' ;;
  cartpole_delay) BASE=(env=cartpole env.reward_delay=25 env.max_steps=500 agent=q_lambda qfunction=tile
                        similarity=raw demos=null)
    SIG1='[0.48,0.6,0.0419,0.7]' ;;
  *) echo "sparse_study.sh: unknown env $ENV (mountaincar|acrobot|cartpole_delay)" >&2; exit 2 ;;
esac
CAL=(population=10 seed=1000 train.episodes=300)
reading() {  # name mode q_floor: rho at sigma = one tile width, one population of 30 members
  "${TRAIN[@]}" "${BASE[@]}" "${CAL[@]}" shaping=introspective shaping.mode=$2 shaping.q_floor=$3 \
      shaping.rho=0.01,0.05,0.2 "similarity.sigma=$SIG1" hydra.launcher.n_workers=1 hydra.sweep.dir=$OUT/calib/$ENV/$1
}
case $PHASE in
  calibrate)
    { "${TRAIN[@]}" "${BASE[@]}" "${CAL[@]}" shaping=none hydra.launcher.n_workers=1 \
          hydra.sweep.dir=$OUT/calib/$ENV/baseline; reading env_min max_product env_min; } &
    { reading nearest nearest none; reading queue_min max_product queue_min; } &
    wait ;;
  sil)
    "${TRAIN[@]}" "${BASE[@]}" "${CAL[@]}" shaping=none agent.sil_weight=0.05,0.2,1.0 \
        hydra.launcher.n_workers=2 hydra.sweep.dir=$OUT/calib/$ENV/sil ;;
  test)
    CHOICE=studies/sparse/choice_$ENV.env
    [[ -f $CHOICE ]] || { echo "sparse_study.sh: no pre-registered choice $CHOICE" >&2; exit 2; }
    # shellcheck disable=SC1090
    source "$CHOICE"   # MODE, FLOOR, RHO, SIGMA, SIL
    TEST=(population=30 seed=0 train.episodes=500 hydra.launcher.n_workers=2)
    INTRO=(shaping.mode=$MODE shaping.q_floor=$FLOOR shaping.rho=$RHO "similarity.sigma=$SIGMA")
    "${TRAIN[@]}" "${BASE[@]}" "${TEST[@]}" shaping=none,introspective "${INTRO[@]}" \
        agent.sil_weight=0,$SIL hydra.sweep.dir=$OUT/test/$ENV ;;
  *) echo "sparse_study.sh: unknown phase $PHASE (calibrate|sil|test)" >&2; exit 2 ;;
esac
