#!/usr/bin/env bash
# Regenerates results/any_robot/<robot>/reach_image_analytic_limits.json: the analytic-model image
# goals (10 random, inside the image, 5 s, seed 0) with the image goal's joint-limit weighting on
# (agent.image_limit_margin=0.2 rad, opt-in; torch_aif.inference.goals.ImageGoal), beside
# reach_image_analytic.json (the same protocol without it, train/robots.py).
# Runs go to runs/reach/ (ignored); an existing run directory is resumed: delete runs/reach/s11_*_lim.
# ~15-25 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in panda arm3dof ur5; do
  RO=$(robot_override $robot)
  python train/reach.py $RO predictor=analytic goal.kind=image goal.n_random=10 agent.image_limit_margin=0.2 \
    figures=false progress=false name=s11_${robot}_image_lim
  cp runs/reach/s11_${robot}_image_lim/metrics.json results/any_robot/$robot/reach_image_analytic_limits.json
done
# The learned models' paper protocol on the redundant arms, the weighting on (*_lim) and off
# (*_limoff), both at the same commit (session 20, at bc7e8cb; the paper_structured*.json and
# paper_mlpinertial*.json of structured_commands.sh are older): the evidence for making it the default.
for robot in panda arm3dof ur5; do
  RO=$(robot_override $robot)
  python train/paper.py agent_backend=eager $RO g_v=projective h=inertial agent.image_limit_margin=0.2 \
    progress=false name=lim_${robot}_structured
  copy lim_${robot}_structured $robot structured_lim
  python train/paper.py agent_backend=eager $RO g_v=projective h=inertial progress=false name=s20_${robot}_structured
  copy s20_${robot}_structured $robot structured_limoff
done
python train/paper.py agent_backend=eager robot=panda predictor=mlp h=inertial agent.image_limit_margin=0.2 \
  progress=false name=lim_panda_mlpinertial
copy lim_panda_mlpinertial panda mlpinertial_lim
python train/paper.py agent_backend=eager robot=panda predictor=mlp h=inertial progress=false name=s20_panda_mlp_inertial
copy s20_panda_mlp_inertial panda mlpinertial_limoff
python train/readme_tables.py
