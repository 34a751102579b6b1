#!/usr/bin/env bash
# Reaching with the belief step at speed (agent.scheme=implicit agent.predict_jerk=true), analytic
# models, the home goal + 20 random joint goals, 5 s each, seed 0, at af456aa (session 21): does
# the direct action path, which reads the same mu2, still reach? Beside the default step's
# results/any_robot/<robot>/reach_joint_analytic.json (train/robots.py, an earlier commit).
# Writes results/any_robot/<robot>/reach_joint_analytic_implicit.json. ~15-35 min per run on 2 cores.
# The Panda's and the 3-DOF arm's files are from the same command at 8586433 (session 22,
# candidate_commands.sh, run names s22_*).
# usage: bash results/any_robot/reach_scheme_commands.sh [robot ...]   (default: ur5 default)
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
robots=${*:-ur5 default}
for robot in $robots; do
  run=s21_${robot}_reach_joint_implicit
  python train/reach.py $(robot_override $robot) predictor=analytic goal.n_random=20 duration=5.0 \
    agent.scheme=implicit agent.predict_jerk=true progress=false name=$run
  cp runs/reach/$run/metrics.json results/any_robot/$robot/reach_joint_analytic_implicit.json
done
