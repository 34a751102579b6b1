#!/usr/bin/env bash
# Regenerates results/mujoco/: the paper command in the built-in world and in MuJoCo (sim=mujoco),
# seed 0, per learner; each run's metrics and its stages' metrics. The gp and mlp columns were made
# with the eager agent (paper's default then): agent_backend=eager reproduces them. ~5-10 min per run.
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
  python train/paper.py agent_backend=eager sim=mujoco predictor=$kind progress=false name=mj_mujoco_$kind
  keep mj_mujoco_$kind mujoco $kind
done
# the learners that know the kinematics (session 17; agent_backend=auto runs them eagerly)
python train/paper.py g_v=projective h=inertial progress=false name=mj_builtin_structured
keep mj_builtin_structured builtin structured
python train/paper.py sim=mujoco g_v=projective h=inertial progress=false name=mj_mujoco_structured
keep mj_mujoco_structured mujoco structured
python train/readme_tables.py
