#!/usr/bin/env bash
# Regenerates results/any_robot/<robot>/*_gov*.json: the exploration oscillator with its speed
# governor at the URDF velocity limits (`+learn.oscillator.rule.max_speed=1.0
# +oscillator.rule.max_speed=1.0`: torch_aif.sim.scaled_exploration's max_speed; off by default),
# everything else the default config, seed 0, no file edits per robot.
# Without the governor the scaled oscillator drives every arm beyond its velocity limits
# (explore_speed.json vs explore_speed_gov.json below), and the UR5's perceive stage loses the
# arm (perceive_analytic.json, 0.34 rad).
# Runs go to runs/ (ignored); a run directory that exists is resumed (a finished run is not
# re-run): delete runs/*/s10_* to start afresh. ~5-20 min per run on 2 cores.
set -euo pipefail
# agent_backend=eager: these runs were made with the eager agent, paper's default before
# agent_backend=auto (session 17); pinned so that the commands regenerate the committed numbers
cd "$(dirname "$0")/../.."
GOV="+learn.oscillator.rule.max_speed=1.0 +oscillator.rule.max_speed=1.0"
source results/any_robot/common.sh
# the exploration's speeds and coverage, 60 s, one arm, governor off and on (explore.json's
# peak_speed_ratio, over_velocity_limit_fraction, window_pair_grid_fraction)
for robot in default arm3dof ur5 panda; do
  RO=$(robot_override $robot)
  python train/explore.py $RO duration=60 progress=false name=s10_${robot}
  python train/explore.py $RO duration=60 +oscillator.rule.max_speed=1.0 progress=false name=s10_${robot}_gov
  cp runs/explore/s10_${robot}/metrics.json results/any_robot/$robot/explore_speed.json
  cp runs/explore/s10_${robot}_gov/metrics.json results/any_robot/$robot/explore_speed_gov.json
done
# the UR5's perceive stage with the analytic models, the governor on (cf. perceive_analytic.json)
python train/perceive.py robot=ur5 predictor=analytic +oscillator.rule.max_speed=1.0 log_period=0.001 \
  progress=false name=s10_ur5_gov_analytic
cp runs/perceive/s10_ur5_gov_analytic/metrics.json results/any_robot/ur5/perceive_analytic_gov.json
# the paper protocol with the structured learners (cf. paper_structured*.json)
for robot in ur5 panda arm3dof; do
  RO=$(robot_override $robot)
  python train/paper.py agent_backend=eager $RO g_v=projective h=inertial $GOV progress=false name=s10_${robot}_structured_gov
  copy s10_${robot}_structured_gov $robot structured_gov
done
# the default arm with the GP and the MLP (cf. the paper table's rows)
for kind in gp mlp; do
  python train/paper.py agent_backend=eager predictor=$kind $GOV progress=false name=s10_default_${kind}_gov
  copy s10_default_${kind}_gov default ${kind}_gov
done
python train/readme_tables.py
