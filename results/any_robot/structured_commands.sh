#!/usr/bin/env bash
# Regenerates results/any_robot/<robot>/paper_structured*.json and paper_mlpinertial*.json:
# the paper protocol (explore 5 s x 32 arms, learn, perceive, reach home + 20 joint goals and 10
# image goals) on every robot with the learners that know the URDF's kinematics:
#   structured:  g_v=projective (camera learned) h=inertial (inertial parameters learned)
#   mlpinertial: g_v=mlp h=inertial (Panda and UR5 only)
# Default config otherwise, seed 0, no file edits per robot. Runs go to runs/paper/ (ignored);
# the metrics of the whole run and of its stages are copied here. ~5-10 min per run on 2 cores.
# A run directory that exists is resumed (a finished run is not re-run): delete runs/paper/s9_* to start afresh.
set -euo pipefail
# agent_backend=eager: these runs were made with the eager agent, paper's default before
# agent_backend=auto (session 17); pinned so that the commands regenerate the committed numbers
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in default arm3dof ur5 panda; do
  RO=$(robot_override $robot)
  python train/paper.py agent_backend=eager $RO g_v=projective h=inertial progress=false name=s9_${robot}_structured
  copy s9_${robot}_structured $robot structured
done
for robot in ur5 panda; do
  python train/paper.py agent_backend=eager robot=$robot predictor=mlp h=inertial progress=false name=s9_${robot}_mlp_inertial
  copy s9_${robot}_mlp_inertial $robot mlpinertial
done
# Noisy sensors per robot: results/any_robot/noisy_commands.sh (session 11, with the goal's speed cap)
# The UR5's perceive stage with the analytic models: 2 s, and 1.2 s logged at every step (the
# belief loses the arm when the shoulder pan spins at ~26 rad/s: qd in its trajectory.npz)
python train/perceive.py robot=ur5 predictor=analytic duration=2.0 progress=false name=s9_ur5_analytic
python train/perceive.py robot=ur5 predictor=analytic duration=1.2 log_period=0.001 progress=false name=s9_ur5_analytic_fine
cp runs/perceive/s9_ur5_analytic/metrics.json results/any_robot/ur5/perceive_analytic.json
cp runs/perceive/s9_ur5_analytic_fine/metrics.json results/any_robot/ur5/perceive_analytic_1p2s.json
# Adaptation on a second arm (0.5 kg payload at 5 s) with the structured learners
python train/adapt.py robot.urdf=tests/assets/arm3dof_skew.urdf g_v=projective h=inertial progress=false \
  figures=false online.learn_g_v=false name=s9_arm3dof_adapt_structured
cp runs/adapt/s9_arm3dof_adapt_structured/metrics.json results/any_robot/arm3dof/adapt_structured.json
# ... with the change prior (h.options.prior_rows=100, opt-in) and the trust region, and with
# prior_rows=0 (the default), 12.5 s each (session 10; the run above predates both)
python train/adapt.py robot.urdf=tests/assets/arm3dof_skew.urdf g_v=projective h=inertial duration=12.5 \
  h.options.prior_rows=100 progress=false online.learn_g_v=false name=s10_arm3dof_adapt_prior100
python train/adapt.py robot.urdf=tests/assets/arm3dof_skew.urdf g_v=projective h=inertial duration=12.5 \
  h.options.prior_rows=0 progress=false online.learn_g_v=false name=s10_arm3dof_adapt_prior0
cp runs/adapt/s10_arm3dof_adapt_prior100/metrics.json results/any_robot/arm3dof/adapt_structured_prior100_12s.json
cp runs/adapt/s10_arm3dof_adapt_prior0/metrics.json results/any_robot/arm3dof/adapt_structured_prior0_12s.json
python train/readme_tables.py
