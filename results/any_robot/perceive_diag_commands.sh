#!/usr/bin/env bash
# The UR5's perceive stage with the analytic models (2 s, seed 0) at ccbe291 (session 20): the
# default (agent.n_iter=4 is perceive's default), more belief sub-steps, and a weaker dynamics
# term (agent.p_h / 10 and / 100, before the scaling rule's f_h) and each free-energy term off, to find
# why the belief loses the arm (README, the any-robot section; results/any_robot/ur5/perceive_analytic_*.json). Diagnosis
# only: none of these is a default. ~3-6 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
# name:overrides (comma-separated); the terms of the free energy switched off one by one
for v in nit4:agent.n_iter=4 nit8:agent.n_iter=8 ph0.002:agent.p_h=0.002 ph0.0002:agent.p_h=0.0002 \
    ph0:agent.p_h=0 novis:agent.p_v=0,agent.p_vd=0 novd:agent.p_vd=0 ph0_novd:agent.p_h=0,agent.p_vd=0 \
    enc:agent.p_h=0,agent.p_v=0,agent.p_vd=0 ph10_pvd10:agent.p_h=0.002,agent.p_vd=0.0001 \
    ph100_pvd100:agent.p_h=0.0002,agent.p_vd=0.00001; do
  name=${v%%:*}
  python train/perceive.py robot=ur5 predictor=analytic duration=2.0 $(echo "${v#*:}" | tr , ' ') progress=false figures=false name=ur5_$name
  cp runs/perceive/ur5_$name/metrics.json results/any_robot/ur5/perceive_analytic_$name.json
  # per arm: RMSE after 1 s, when the belief first leaves the arm by more than 0.05 rad
  python results/any_robot/tools/belief_loss_summary.py runs/perceive/ur5_$name \
    results/any_robot/ur5/perceive_analytic_${name}_belief.json
done
# the h term's stiffness against joint speed, per robot
python results/any_robot/tools/velocity_stiffness.py > results/any_robot/velocity_stiffness.txt
