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
robots=${*:-ur5 default}
for robot in $robots; do
  for v in jerk:agent.predict_jerk=true implicit_nojerk:agent.scheme=implicit; do
    name=${v%%:*}
    run=s21_${robot}_perceive_$name
    python train/perceive.py $(robot_override $robot) predictor=analytic duration=2.0 \
      $(echo "${v#*:}" | tr , ' ') progress=false figures=false name=$run
    cp runs/perceive/$run/metrics.json results/any_robot/$robot/perceive_scheme_$name.json
    python results/any_robot/tools/belief_loss_summary.py runs/perceive/$run \
      results/any_robot/$robot/perceive_scheme_${name}_belief.json
  done
done
