#!/usr/bin/env bash
# Ablation of the belief step at speed (perceive, analytic models, 2 s, 4 arms, seed 0, at
# af456aa, session 21): each of its two parts alone, on the UR5 and the default arm.
#   jerk:     agent.predict_jerk=true (the default predict_correct scheme, explicit descent)
#   implicit_nojerk: agent.scheme=implicit (mu2 held over the step)
# Writes results/any_robot/<robot>/perceive_scheme_{jerk,implicit_nojerk}.json and _belief.json
# (README table any_robot_perceive_scheme, extra rows). ~2-7 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in ${*:-ur5 default}; do
  for v in jerk:agent.predict_jerk=true implicit_nojerk:agent.scheme=implicit; do
    perceive_scheme $robot "" $v predictor=analytic
  done
done
