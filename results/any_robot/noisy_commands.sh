#!/usr/bin/env bash
# Regenerates results/any_robot/<robot>/reach_noisy_*.json and learn_noisy_structured.json:
# noisy sensors (sim=noisy agent=noisy: 0.01 rad, 0.05 rad/s, 1 px; Huber sensory energies; the
# goal's attractor cruising at no more than the URDF velocity limits, agent.goal_speed_fraction=1),
# home + 20 random joint goals, 5 s, seed 0, default config otherwise, no file edits per robot:
#   analytic:   the true models
#   structured: g_v=projective h=inertial learned in the run (5 s x 32 arms of exploration under
#               the same noise), online learning on while reaching
# Runs go to runs/reach/ (ignored); a run directory that exists is resumed (a finished run is
# not re-run): delete runs/reach/s11_* to start afresh. ~7-12 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in default arm3dof ur5 panda; do
  RO=$(robot_override $robot)
  N="$RO sim=noisy agent=noisy goal.n_random=20 figures=false progress=false"
  python train/reach.py $N predictor=analytic name=s11_${robot}_noisy_analytic
  python train/reach.py $N g_v=projective h=inertial name=s11_${robot}_noisy_structured
  cp "runs/reach/s11_${robot}_noisy_analytic/metrics.json" "results/any_robot/$robot/reach_noisy_analytic.json"
  cp "runs/reach/s11_${robot}_noisy_structured/metrics.json" "results/any_robot/$robot/reach_noisy_structured.json"
  cp "runs/reach/s11_${robot}_noisy_structured/learn/metrics.json" "results/any_robot/$robot/learn_noisy_structured.json"
done
python train/readme_tables.py
