#!/usr/bin/env bash
# The perceive stage on the default arm with the paper's learners (predictor=mlp, predictor=gp,
# learned in the run: 5 s x 32 arms), default belief step against agent.scheme=implicit
# agent.predict_jerk=true, 2 s x 4 arms, seed 0, at af456aa (session 21). Writes
# results/any_robot/default/perceive_scheme_<mlp|gp>_{default,implicit}.json and _belief.json
# (README table any_robot_perceive_scheme_paper_learners). ~3-8 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for kind in ${*:-mlp gp}; do
  for v in default: $IMPLICIT; do perceive_scheme default $kind $v predictor=$kind; done
done
