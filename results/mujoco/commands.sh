#!/usr/bin/env bash
# Regenerates results/mujoco/: the paper command in the built-in world and in MuJoCo (sim=mujoco),
# seed 0, per learner; each run's metrics and its stages' metrics. The gp and mlp columns are made
# with the eager agent (paper's default when they were first made): agent_backend=eager reproduces
# them. ~5-10 min per run. The paper runs of all three folders were made at 9502d45 (session 20,
# two at a time on the 2 cores); the explore runs at bc7e8cb.
#   builtin/     the built-in world (its vd is the instantaneous image velocity: vd_window 0)
#   mujoco_vd0/  MuJoCo, the agent reading the detector's vd as instantaneous (agent.vd_window=0,
#                what the agent did before vd_window existed)
#   mujoco/      MuJoCo, the default: vd_window filled from the world (the 10 ms frame period)
set -euo pipefail
cd "$(dirname "$0")/../.."
keep() {  # keep <run name> <world> <kind>
  local src="runs/paper/$1" dst="results/mujoco/$2" st
  mkdir -p "$dst"
  cp "$src/metrics.json" "$dst/paper_$3.json"
  for st in learn perceive reach_joint reach_image; do cp "$src/$st/metrics.json" "$dst/paper_$3_$st.json"; done
}
for kind in gp mlp; do
  python train/paper.py agent_backend=eager predictor=$kind progress=false name=mj_builtin_$kind
  keep mj_builtin_$kind builtin $kind
  python train/paper.py agent_backend=eager sim=mujoco predictor=$kind agent.vd_window=0 progress=false name=mj_mujoco_$kind
  keep mj_mujoco_$kind mujoco_vd0 $kind
  python train/paper.py agent_backend=eager sim=mujoco predictor=$kind progress=false name=mjvd_$kind
  keep mjvd_$kind mujoco $kind
done
# the learners that know the kinematics (session 17; agent_backend=auto runs them eagerly)
python train/paper.py g_v=projective h=inertial progress=false name=mj_builtin_structured
keep mj_builtin_structured builtin structured
python train/paper.py sim=mujoco g_v=projective h=inertial agent.vd_window=0 progress=false name=mj_mujoco_structured
keep mj_mujoco_structured mujoco_vd0 structured
python train/paper.py sim=mujoco g_v=projective h=inertial progress=false name=mjvd_structured
keep mjvd_structured mujoco structured
# explore (Fig. 3) in MuJoCo: the detected marker path, 10 s, seed 0, three bodies (session 19)
python train/explore.py sim=mujoco duration=10 tensorboard=false name=mj_default
cp runs/explore/mj_default/metrics.json results/mujoco/explore/default_10s.json
python train/explore.py sim=mujoco duration=10 tensorboard=false robot=panda name=mj_panda
cp runs/explore/mj_panda/metrics.json results/mujoco/explore/panda_10s.json
python train/explore.py sim=mujoco duration=10 tensorboard=false robot.urdf=tests/assets/arm3dof_skew.urdf name=mj_arm3dof
cp runs/explore/mj_arm3dof/metrics.json results/mujoco/explore/arm3dof_10s.json
python train/readme_tables.py
