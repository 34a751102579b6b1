#!/usr/bin/env bash
# The perceive stage with models learned in the run by the learners that know the kinematics
# (g_v=projective h=inertial; learn 5 s x 32 arms, then perceive 2 s x 4 arms, seed 0) on every
# robot, with the default belief step and with agent.scheme=implicit agent.predict_jerk=true, at
# af456aa (session 21). Writes results/any_robot/<robot>/perceive_scheme_learned_{default,implicit}.json
# and ..._belief.json. README table any_robot_perceive_scheme_learned. ~4-10 min per run on 2 cores.
# usage: bash results/any_robot/perceive_scheme_learned_commands.sh [robot ...]   (default: all four)
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
robots=${*:-default arm3dof ur5 panda}
for robot in $robots; do
  for v in default: implicit:agent.scheme=implicit,agent.predict_jerk=true; do
    name=${v%%:*}
    run=s21_${robot}_perceive_learned_$name
    python train/perceive.py $(robot_override $robot) g_v=projective h=inertial duration=2.0 \
      $(echo "${v#*:}" | tr , ' ') progress=false figures=false name=$run
    cp runs/perceive/$run/metrics.json results/any_robot/$robot/perceive_scheme_learned_$name.json
    python results/any_robot/tools/belief_loss_summary.py runs/perceive/$run \
      results/any_robot/$robot/perceive_scheme_learned_${name}_belief.json
  done
done
