#!/usr/bin/env bash
# Noisy sensors on the Panda with the belief step at speed (agent.scheme=implicit
# agent.predict_jerk=true): the run of results/any_robot/noisy_commands.sh with the structured
# learners (g_v=projective h=inertial learned in the run under the noise; 16/21 joint goals with
# the default step, reach_noisy_structured.json), at af456aa (session 21). Writes
# results/any_robot/panda/reach_noisy_structured_implicit.json. ~20-30 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
N="robot=panda sim=noisy agent=noisy goal.n_random=20 figures=false progress=false online.learn_g_v=false"
python train/reach.py $N g_v=projective h=inertial agent.scheme=implicit agent.predict_jerk=true \
  name=s21_panda_noisy_structured_implicit
cp runs/reach/s21_panda_noisy_structured_implicit/metrics.json \
  results/any_robot/panda/reach_noisy_structured_implicit.json
