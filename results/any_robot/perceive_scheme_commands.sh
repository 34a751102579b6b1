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
robots=${*:-default arm3dof ur5 panda}
for robot in $robots; do
  for v in default: implicit:agent.scheme=implicit,agent.predict_jerk=true; do
    name=${v%%:*}
    run=s21_${robot}_perceive_$name
    python train/perceive.py $(robot_override $robot) predictor=analytic duration=2.0 \
      $(echo "${v#*:}" | tr , ' ') progress=false figures=false name=$run
    cp runs/perceive/$run/metrics.json results/any_robot/$robot/perceive_scheme_$name.json
    python results/any_robot/tools/belief_loss_summary.py runs/perceive/$run \
      results/any_robot/$robot/perceive_scheme_${name}_belief.json
  done
done
