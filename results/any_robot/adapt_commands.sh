#!/usr/bin/env bash
# Regenerates results/any_robot/arm3dof/adapt_{mlp,gp}{,_g_v_online}.json (issue 10: adaptation on a second
# arm). The 3-DOF skew arm of tests/assets (unseen by every default), adapt's default config:
# models learned in the run (32 arms x 5 s), then 25 s of reaching with a 0.5 kg payload at 5 s,
# h learned online. The structured row of the same table comes from structured_commands.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."
for p in mlp gp; do
  python train/adapt.py robot.urdf=tests/assets/arm3dof_skew.urdf predictor=$p progress=false figures=false online.learn_g_v=false \
    name=s14_arm3dof_$p &
done
wait
for p in mlp gp; do
  cp "runs/adapt/s14_arm3dof_$p/metrics.json" "results/any_robot/arm3dof/adapt_$p.json"
done
# the same at adapt's default since g_v learns online too (online.learn_g_v)
for p in mlp gp; do
  python train/adapt.py robot.urdf=tests/assets/arm3dof_skew.urdf predictor=$p progress=false figures=false \
    name=s15_arm3dof_${p}_g &
done
wait
for p in mlp gp; do
  cp "runs/adapt/s15_arm3dof_${p}_g/metrics.json" "results/any_robot/arm3dof/adapt_${p}_g_v_online.json"
done
# the GP row's recent h error over time (its trajectory.npz), for the README's reading of its spike
python -c "import json, numpy as np; z = np.load('runs/adapt/s15_arm3dof_gp_g/trajectory.npz'); \
json.dump({'t': [round(float(x), 4) for x in z['t_h_err']], 'h_err': [float(x) for x in z['h_err']]}, \
open('results/any_robot/arm3dof/adapt_gp_g_v_online_h_err.json', 'w'))"
# the GP row with the change detector's medians (online.change_statistic=median, session 16)
python train/adapt.py robot.urdf=tests/assets/arm3dof_skew.urdf predictor=gp progress=false figures=false \
  online.change_statistic=median name=s16_arm3dof_gp_g_median
cp runs/adapt/s16_arm3dof_gp_g_median/metrics.json results/any_robot/arm3dof/adapt_gp_g_v_online_median.json
