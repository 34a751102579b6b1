#!/usr/bin/env bash
# Regenerates results/any_robot/<robot>/explore_seed{1,2,3}.json: the any-robot protocol's
# exploration stage (train/robots.py: 60 s, one arm, the default oscillator; its seed-0 run is
# explore.json) for seeds 1-3 (session 20, at ccbe291; seed 0 rerun there equals explore.json).
# ~30-60 s per run.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in default arm3dof ur5 panda; do
  RO=$(robot_override $robot)
  for s in 1 2 3; do
    python train/explore.py $RO duration=60 tensorboard=false seed=$s name=s20_${robot}_explore_s$s
    cp runs/explore/s20_${robot}_explore_s$s/metrics.json results/any_robot/$robot/explore_seed$s.json
  done
done
python train/readme_tables.py
