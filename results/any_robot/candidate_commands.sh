#!/usr/bin/env bash
# The opt-in options that fix issue 10's open items, on together, as a candidate default config:
#   agent.scheme=implicit agent.predict_jerk=true   (the belief step at speed, session 21)
#   agent.image_limit_margin=0.2                    (the image goal's joint-limit weighting, session 11)
# each protocol beside the same protocol with the default config, both at one commit (8586433,
# session 22; the structured learners' default-config runs of the redundant arms are the
# paper_structured_limoff*.json of limits_commands.sh, at bc7e8cb, whose default path is the same
# code: session 21 checked its states bit for bit). Seed 0, eager agent for the structured and
# analytic models (as their committed tables), paper's default backend for the gp and the mlp.
# README tables any_robot_candidate, any_robot_candidate_analytic, any_robot_candidate_paper,
# mujoco_candidate, any_robot_perceive_scheme_noisy (its 3-DOF and Panda rows).
# Runs go to runs/ (ignored); an existing run directory is resumed: delete runs/*/s22_* to start afresh.
# ~10-25 min per run on 2 cores (two at a time).
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
CAND="agent.scheme=implicit agent.predict_jerk=true agent.image_limit_margin=0.2"
# the paper protocol with the learners that know the kinematics (g_v=projective h=inertial)
for robot in ur5 panda arm3dof default; do
  python train/paper.py agent_backend=eager $(robot_override $robot) g_v=projective h=inertial $CAND \
    progress=false name=s22_${robot}_structured_cand
  copy s22_${robot}_structured_cand $robot structured_candidate
done
python train/paper.py agent_backend=eager g_v=projective h=inertial progress=false name=s22_default_structured_base
copy s22_default_structured_base default structured_limoff   # the 2-DOF arm is not redundant: no weighting to turn off
# the analytic models: home + 20 joint goals (the limit weighting is the image goal's) and 10 image goals, 5 s
for robot in panda arm3dof; do
  python train/reach.py $(robot_override $robot) predictor=analytic goal.n_random=20 duration=5.0 \
    agent.scheme=implicit agent.predict_jerk=true progress=false name=s22_${robot}_reach_joint_implicit
  cp runs/reach/s22_${robot}_reach_joint_implicit/metrics.json results/any_robot/$robot/reach_joint_analytic_implicit.json
done
for robot in panda arm3dof ur5 default; do
  python train/reach.py $(robot_override $robot) predictor=analytic goal.kind=image goal.n_random=10 $CAND \
    figures=false progress=false name=s22_${robot}_image_candidate
  cp runs/reach/s22_${robot}_image_candidate/metrics.json results/any_robot/$robot/reach_image_analytic_candidate.json
done
# the paper's learners on the default arm (paper's default, compiled agent step)
for kind in gp mlp; do
  python train/paper.py predictor=$kind $CAND progress=false name=s22_default_${kind}_candidate
  copy s22_default_${kind}_candidate default ${kind}_candidate
  python train/paper.py predictor=$kind progress=false name=s22_default_${kind}_limoff
  copy s22_default_${kind}_limoff default ${kind}_limoff
done
# the MuJoCo world (sim=mujoco, vd_window from the world), beside results/mujoco/mujoco/ (at 9502d45,
# results/mujoco/commands.sh; the gp with the eager agent as there)
mkdir -p results/mujoco/candidate
python train/paper.py agent_backend=eager sim=mujoco predictor=gp $CAND progress=false name=s22_mjvd_gp_cand
python train/paper.py sim=mujoco g_v=projective h=inertial $CAND progress=false name=s22_mjvd_structured_cand
for kind in gp structured; do
  cp runs/paper/s22_mjvd_${kind}_cand/metrics.json results/mujoco/candidate/paper_$kind.json
  for st in learn perceive reach_joint reach_image; do
    cp runs/paper/s22_mjvd_${kind}_cand/$st/metrics.json results/mujoco/candidate/paper_${kind}_$st.json
  done
done
# noisy sensors' perceive stage on the two arms session 21 did not run (the same script, at 8586433)
bash results/any_robot/perceive_scheme_noisy_commands.sh arm3dof panda
# ... and with the Huber sensory energies of agent=noisy off (a diagnostic: the arms the new step
# loses there are never captured from the start offset)
# and with them beyond 3 standard deviations instead of 1 (agent.sensor_huber=3)
for robot in arm3dof panda; do
  perceive_scheme $robot noisy implicit_nohuber:agent.scheme=implicit,agent.predict_jerk=true,agent.sensor_huber=0 \
    predictor=analytic sim=noisy agent=noisy
  perceive_scheme $robot noisy implicit_huber3:agent.scheme=implicit,agent.predict_jerk=true,agent.sensor_huber=3 \
    predictor=analytic sim=noisy agent=noisy
done
python train/readme_tables.py
