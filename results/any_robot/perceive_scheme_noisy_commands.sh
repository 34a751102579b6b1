#!/usr/bin/env bash
# The perceive stage with noisy sensors (sim=noisy agent=noisy: 0.01 rad, 0.05 rad/s, 1 px; the
# noisy preset's precisions, Huber sensory energies), analytic models, 2 s x 4 arms, seed 0, default belief
# step against agent.scheme=implicit agent.predict_jerk=true, at af456aa (session 21: the UR5 and the
# default arm; the 3-DOF arm and the Panda at 8586433, session 22, candidate_commands.sh). Writes
# results/any_robot/<robot>/perceive_scheme_noisy_{default,implicit}.json and _belief.json
# (README table any_robot_perceive_scheme_noisy). ~3-8 min per run on 2 cores.
# usage: bash results/any_robot/perceive_scheme_noisy_commands.sh [robot ...]   (default: ur5 default)
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in ${*:-ur5 default}; do
  for v in default: $IMPLICIT; do perceive_scheme $robot noisy $v predictor=analytic sim=noisy agent=noisy; done
done
