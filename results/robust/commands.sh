#!/usr/bin/env bash
# Regenerates results/robust/*/*.json (issue 14: glitching sensors, online learning from them).
# sim=noisy agent=noisy (0.01 rad, 0.05 rad/s, 1 px; Huber sensory energies, c = 1), GP models
# learned under that noise, home goal + 10 random joint goals, 5 s, seed 0. Glitches: 0.1 % of the
# readings of every modality multiplied by 1e3 (sim.noise.glitch_rate=0.001). Runs go to runs/
# (ignored); the metrics are copied here.
set -euo pipefail
cd "$(dirname "$0")/../.."
N="sim=noisy progress=false"
L="learn.duration=5 learn.eval_period=1.0 learn.heldout_duration=3.0"
G="sim.noise.glitch_rate=0.001 online.qdd_glitch=drop"   # drop: the default until session 16 (replace since)
GR="sim.noise.glitch_rate=0.001 online.qdd_glitch=replace"
for robot in default arm3dof; do
  if [ "$robot" = default ]; then RO=""; else RO="robot.urdf=tests/assets/arm3dof_skew.urdf"; fi
  python train/learn.py predictor=gp $N $L $RO name=robust_${robot}_gp
  R="predictor=gp $N agent=noisy goal.n_random=10 figures=false online.learn_g_v=false $RO pretrained=runs/learn/robust_${robot}_gp"
  python train/reach.py $R name=robust_${robot}_noisy
  python train/reach.py $R $G learn_online=false name=robust_${robot}_glitch_off
  python train/reach.py $R $G name=robust_${robot}_glitch
  for r in learn/robust_${robot}_gp reach/robust_${robot}_noisy reach/robust_${robot}_glitch_off reach/robust_${robot}_glitch; do
    cp "runs/$r/metrics.json" "results/robust/$robot/$(basename "$r").json"
  done
done
# the row "before the Hampel windows" was measured at commit c71c8b9 (same command as the
# last reach above, default arm): results/robust/default/robust_default_glitch_before_hampel.json
# adaptation with and without the outlier gate (noise-free, mlp, 0.5 kg at 5 s; configs/adapt.yaml
# sets agent.goal_ki=0), and the run with the goal's integral action on (agent.goal_ki=1)
python train/learn.py predictor=mlp progress=false name=robust_mlp
python train/adapt.py predictor=mlp progress=false online.learn_g_v=false pretrained=runs/learn/robust_mlp name=robust_adapt_gate
python train/adapt.py predictor=mlp progress=false online.learn_g_v=false pretrained=runs/learn/robust_mlp +h.gate.enabled=false name=robust_adapt_nogate
python train/adapt.py predictor=mlp progress=false online.learn_g_v=false pretrained=runs/learn/robust_mlp agent.goal_ki=1.0 name=robust_adapt_ki1
# the default arm's GP again with the glitching readings replaced in the smoothed windows (session 16)
python train/reach.py predictor=gp $N agent=noisy goal.n_random=10 figures=false online.learn_g_v=false \
  pretrained=runs/learn/robust_default_gp $GR name=robust_default_glitch_rep
cp runs/reach/robust_default_glitch_rep/metrics.json results/robust/default/robust_default_glitch_rep.json
cp runs/adapt/robust_adapt_gate/metrics.json results/robust/default/adapt_mlp_gate.json
cp runs/adapt/robust_adapt_nogate/metrics.json results/robust/default/adapt_mlp_nogate.json
cp runs/adapt/robust_adapt_ki1/metrics.json results/robust/default/adapt_mlp_gate_goal_ki1.json
# the 3-DOF arm with the learners that know the kinematics (g_v=projective h=inertial), learned
# under the noise, then the same two reaches (noisy; noisy + 0.1 % glitches, online learning on)
S="g_v=projective h=inertial robot.urdf=tests/assets/arm3dof_skew.urdf"
python train/learn.py $S $N $L name=robust_arm3dof_structured
R="$S $N agent=noisy goal.n_random=10 figures=false online.learn_g_v=false pretrained=runs/learn/robust_arm3dof_structured"
python train/reach.py $R name=robust_arm3dof_structured_noisy
python train/reach.py $R $G name=robust_arm3dof_structured_glitch
python train/reach.py $R $GR name=robust_arm3dof_structured_glitch_rep
for r in learn/robust_arm3dof_structured reach/robust_arm3dof_structured_noisy reach/robust_arm3dof_structured_glitch \
         reach/robust_arm3dof_structured_glitch_rep; do
  cp "runs/$r/metrics.json" "results/robust/arm3dof/$(basename "$r").json"
done
