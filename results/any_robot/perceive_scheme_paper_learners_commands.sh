#!/usr/bin/env bash
# The perceive stage on the default arm with the paper's learners (predictor=mlp, predictor=gp,
# learned in the run: 5 s x 32 arms), default belief step against agent.scheme=implicit
# agent.predict_jerk=true, 2 s x 4 arms, seed 0, at af456aa (session 21). Writes
# results/any_robot/default/perceive_scheme_<mlp|gp>_{default,implicit}.json and _belief.json
# (README table any_robot_perceive_scheme_paper_learners). ~3-8 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
for kind in ${*:-mlp gp}; do
  for v in default: implicit:agent.scheme=implicit,agent.predict_jerk=true; do
    name=${v%%:*}
    run=s21_default_perceive_${kind}_$name
    python train/perceive.py predictor=$kind duration=2.0 $(echo "${v#*:}" | tr , ' ') \
      progress=false figures=false name=$run
    cp runs/perceive/$run/metrics.json results/any_robot/default/perceive_scheme_${kind}_$name.json
    python results/any_robot/tools/belief_loss_summary.py runs/perceive/$run \
      results/any_robot/default/perceive_scheme_${kind}_${name}_belief.json
  done
done
