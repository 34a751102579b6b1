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
cd "$(dirname "$0")/../.."
copy() {  # copy <run name> <results dir> <kind>
  local run="runs/paper/$1" out="results/any_robot/$2"
  mkdir -p "$out"
  cp "$run/metrics.json" "$out/paper_$3.json"
  for st in learn perceive reach_joint reach_image; do
    cp "$run/$st/metrics.json" "$out/paper_$3_$st.json"
  done
}
for robot in default arm3dof ur5 panda; do
  case $robot in
    default) RO="" ;;
    arm3dof) RO="robot.urdf=tests/assets/arm3dof_skew.urdf" ;;
    *)       RO="robot=$robot" ;;
  esac
  python train/paper.py $RO g_v=projective h=inertial progress=false name=s9_${robot}_structured
  copy s9_${robot}_structured $robot structured
done
for robot in ur5 panda; do
  python train/paper.py robot=$robot predictor=mlp h=inertial progress=false name=s9_${robot}_mlp_inertial
  copy s9_${robot}_mlp_inertial $robot mlpinertial
done
python train/readme_tables.py
