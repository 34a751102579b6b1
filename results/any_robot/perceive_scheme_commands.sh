#!/usr/bin/env bash
# The perceive stage (analytic models, 2 s, 4 arms, seed 0) on every robot with the default belief
# step and with the opt-in belief step at speed (agent.scheme=implicit agent.predict_jerk=true,
# torch_aif/inference/updates.py), at af456aa (session 21). Writes
# results/any_robot/<robot>/perceive_scheme_{default,implicit}.json (the run's metrics.json) and
# ..._belief.json (per arm: RMSE after 1 s, when the belief first leaves the arm by 0.05 rad).
# README table any_robot_perceive_scheme. ~2-7 min per run on 2 cores.
# usage: bash results/any_robot/perceive_scheme_commands.sh [robot ...]   (default: all four)
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in ${*:-default arm3dof ur5 panda}; do
  for v in default: $IMPLICIT; do perceive_scheme $robot "" $v predictor=analytic; done
done
