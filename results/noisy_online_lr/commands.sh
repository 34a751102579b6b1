#!/usr/bin/env bash
# Regenerates results/noisy_online_lr/*.json (issue 14: the MLP's online learning rate while
# reaching with noisy sensors). Default arm, sim=noisy agent=noisy (0.01 rad, 0.05 rad/s, 1 px),
# models learned under that noise as in results/noisy_online/ (32 arms x 5 s, smoothed targets),
# then reach to the home goal + 10 random joint goals for 5 s, goal seeds 0, 1, 2; the 3-DOF arm, seed 0.
# online.lr=null is the rate before (the learner's own decayed rate); 1e-3 was the default after it.
# Runs go to runs/ (ignored); the metrics are copied here. JOBS=2 runs two at a time.
set -euo pipefail
cd "$(dirname "$0")/../.."
JOBS=${JOBS:-2}
N="sim=noisy progress=false"
python train/learn.py predictor=mlp $N learn.duration=5 learn.eval_period=1.0 learn.heldout_duration=3.0 \
  learn.qdd_target=smoothed name=nol_noisy_mlp
python train/learn.py predictor=mlp progress=false name=nol_clean_mlp
# online.learn_g_v=false: g_v fixed while acting, as when these rows were made (reach learns it
# online by default since results/noisy_online_g_v/); the "now" rows name the rate they ran at
R="predictor=mlp goal.n_random=10 figures=false online.learn_g_v=false"
jobs=()
for s in 0 1 2; do
  P="$N agent=noisy $R pretrained=runs/learn/nol_noisy_mlp seed=$s"
  jobs+=("$P online.lr=null name=nol_noisy_before_s$s")
  jobs+=("$P online.lr=1e-3 name=nol_noisy_now_s$s")
  jobs+=("$P online.lr=1e-3 agent.p_v=3e-4 agent.p_vd=2e-5 name=nol_noisy_now_pv_s$s")
  # the neighbours of the default: other rates, fewer new samples per mini-batch, no integral action
  jobs+=("$P online.lr=5e-4 name=nol_noisy_lr5e-4_s$s")
  jobs+=("$P online.lr=3e-4 name=nol_noisy_lr3e-4_s$s")
  jobs+=("$P online.lr=1e-3 online.new_fraction=0.25 name=nol_noisy_nf25_s$s")
  jobs+=("$P online.lr=5e-4 agent.goal_ki=0 name=nol_noisy_lr5e-4_ki0_s$s")
done
jobs+=("progress=false $R pretrained=runs/learn/nol_clean_mlp online.lr=null name=nol_clean_before_s0")
jobs+=("progress=false $R pretrained=runs/learn/nol_clean_mlp online.lr=1e-3 name=nol_clean_now_s0")
# a second body: the 3-DOF skew arm of tests/assets, its own models learned under noise, seed 0
A3=robot.urdf=tests/assets/arm3dof_skew.urdf
python train/learn.py $A3 predictor=mlp $N learn.duration=5 learn.eval_period=1.0 learn.heldout_duration=3.0 \
  learn.qdd_target=smoothed name=nol3_noisy_mlp
P="$A3 $N agent=noisy $R pretrained=runs/learn/nol3_noisy_mlp seed=0"
jobs+=("$P online.lr=null name=nol3_noisy_before_s0")
jobs+=("$P online.lr=1e-3 name=nol3_noisy_now_s0")
printf '%s\n' "${jobs[@]}" | xargs -P "$JOBS" -I{} sh -c 'python train/reach.py {} > /dev/null'
for r in learn/nol_noisy_mlp learn/nol_clean_mlp learn/nol3_noisy_mlp; do
  cp "runs/$r/metrics.json" "results/noisy_online_lr/${r//\//_}.json"
done
for j in "${jobs[@]}"; do
  n=${j##*name=}
  cp "runs/reach/$n/metrics.json" "results/noisy_online_lr/reach_$n.json"
done
