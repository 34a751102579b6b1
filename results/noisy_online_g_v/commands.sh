#!/usr/bin/env bash
# Regenerates results/noisy_online_g_v/*.json (issue 14: learning g_v online too, and the MLP's
# served-weight average, while reaching with noisy sensors). Default arm, sim=noisy agent=noisy
# (0.01 rad, 0.05 rad/s, 1 px), the models learned under that noise as in results/noisy_online_lr/
# (32 arms x 5 s, smoothed targets), then reach to the home goal + 10 random joint goals for 5 s,
# goal seeds 0-5 (3-5 were run after the default was chosen on 0-2); the noise-free models and the
# 3-DOF skew arm, seed 0. Every row names online.lr and online.learn_g_v, so that the commands stay
# what they were when reach's defaults move (the default is now lr 5e-4 with g_v learned online).
# Runs go to runs/ (ignored); the metrics are copied here. JOBS=2 runs two at a time.
set -euo pipefail
cd "$(dirname "$0")/../.."
JOBS=${JOBS:-2}
N="sim=noisy progress=false"
L="learn.duration=5 learn.eval_period=1.0 learn.heldout_duration=3.0 learn.qdd_target=smoothed"
A3=robot.urdf=tests/assets/arm3dof_skew.urdf
S3="g_v=projective h=inertial $A3"
printf '%s\n' "predictor=mlp $N $L name=nol_noisy_mlp" "predictor=mlp progress=false name=nol_clean_mlp" \
  "$A3 predictor=mlp $N $L name=nol3_noisy_mlp" "predictor=gp $N $L name=gvo_noisy_gp" \
  "$S3 $N $L name=gvo3_noisy_structured" | xargs -P "$JOBS" -I{} sh -c 'python train/learn.py {} > /dev/null'
R="predictor=mlp goal.n_random=10 figures=false"
OLD="online.lr=1e-3 online.learn_g_v=false"     # reach's defaults before this change
G5="online.lr=5e-4 online.learn_g_v=true"       # now the default
jobs=()
for s in 0 1 2 3 4 5; do
  P="$N agent=noisy $R pretrained=runs/learn/nol_noisy_mlp seed=$s"
  jobs+=("$P $OLD name=gvo_base_s$s")
  jobs+=("$P $G5 name=gvo_g5_s$s")
  jobs+=("$P $G5 online.qdd_window=0.1 name=gvo_g5_w10_s$s")
done
for s in 0 1 2; do
  P="$N agent=noisy $R pretrained=runs/learn/nol_noisy_mlp seed=$s"
  jobs+=("$P online.lr=1e-3 online.learn_g_v=true name=gvo_g1_s$s")
  jobs+=("$P online.lr=3e-4 online.learn_g_v=true name=gvo_g3_s$s")
  jobs+=("$P $G5 agent.goal_i_band=0.05 name=gvo_g5_band05_s$s")
  # the MLP serving a running average of its trained weights (time constant 1 s), g_v fixed
  jobs+=("$P $OLD online.average_tau=1.0 name=gvo_avg1_s$s")
done
jobs+=("$N agent=noisy $R pretrained=runs/learn/nol_noisy_mlp seed=0 $OLD online.average_tau=3.0 name=gvo_avg3_s0")
jobs+=("progress=false $R pretrained=runs/learn/nol_clean_mlp seed=0 $OLD name=gvo_clean_base_s0")
jobs+=("progress=false $R pretrained=runs/learn/nol_clean_mlp seed=0 $G5 name=gvo_clean_g5_s0")
jobs+=("$A3 $N agent=noisy $R pretrained=runs/learn/nol3_noisy_mlp seed=0 $OLD name=gvo3_base_s0")
jobs+=("$A3 $N agent=noisy $R pretrained=runs/learn/nol3_noisy_mlp seed=0 $G5 name=gvo3_g5_s0")
# + 0.1 % glitches in every modality (results/robust/), the default: the samples g_v learns from
# online carry the glitched detections too (each learner's outlier gate is what stops them)
# (seeds 3-5 of the glitch row, and its control, were run in session 16). The control draws the
# same random numbers as the glitch row (glitch_rate=0.001) but multiplies by glitch_scale=1: the
# same noise sequence without the glitches, so the difference between the two rows is the glitches'
# own (a glitch_rate > 0 draws extra numbers, so the no-glitch row above sees another noise sequence)
# online.qdd_glitch=drop was the default until then (a smoothed window holding a glitch is
# dropped); the last row is the default since (the glitching reading replaced by the window's median)
for s in 0 1 2 3 4 5; do
  P="$N agent=noisy $R pretrained=runs/learn/nol_noisy_mlp seed=$s $G5 sim.noise.glitch_rate=0.001"
  jobs+=("$P online.qdd_glitch=drop name=gvo_g5_glitch_s$s")
  jobs+=("$P online.qdd_glitch=drop sim.noise.glitch_scale=1.0 name=gvo_g5_glitch1_s$s")
  jobs+=("$P online.qdd_glitch=replace name=gvo_g5_glitchrep_s$s")
done
for s in 0 1 2; do
  jobs+=("$N agent=noisy $R pretrained=runs/learn/nol_noisy_mlp seed=$s online.lr=5e-4 online.learn_g_v=false sim.noise.glitch_rate=0.001 online.qdd_glitch=drop name=gvo_g5fix_glitch_s$s")
done
# other learners, the same two settings: the GP (default arm, seeds 0-2) and the learners that
# know the kinematics (g_v=projective h=inertial) on the 3-DOF arm, seed 0
for s in 0 1 2; do
  P="$N agent=noisy goal.n_random=10 figures=false predictor=gp pretrained=runs/learn/gvo_noisy_gp seed=$s"
  jobs+=("$P $OLD name=gvo_gp_base_s$s")
  jobs+=("$P $G5 name=gvo_gp_g5_s$s")
done
P="$S3 $N agent=noisy goal.n_random=10 figures=false pretrained=runs/learn/gvo3_noisy_structured seed=0"
jobs+=("$P $OLD name=gvo3_structured_base_s0")
jobs+=("$P $G5 name=gvo3_structured_g5_s0")
printf '%s\n' "${jobs[@]}" | xargs -P "$JOBS" -I{} sh -c 'python train/reach.py {} > /dev/null'
# the Panda (home + 20 goals, the structured learners learned in the run under the noise), g_v
# online; with g_v fixed it is results/any_robot/panda/reach_noisy_structured.json (noisy_commands.sh)
python train/reach.py robot=panda sim=noisy agent=noisy goal.n_random=20 figures=false progress=false \
  online.learn_g_v=true g_v=projective h=inertial name=gvo_panda_noisy_structured_g > /dev/null
cp runs/reach/gvo_panda_noisy_structured_g/metrics.json results/noisy_online_g_v/reach_gvo_panda_structured_g_s0.json
cp runs/reach/gvo_panda_noisy_structured_g/learn/metrics.json results/noisy_online_g_v/learn_gvo_panda_structured.json
# adapt (0.5 kg at 5 s) with the same noisy MLP: g_v fixed (adapt's default) and learned online
ajobs=("online.learn_g_v=false name=gvo_adapt_base" "online.learn_g_v=true name=gvo_adapt_g")
# + 0.1 % glitches (session 16, online.qdd_glitch=replace, the default since), and the control on the
# same random draws without them (glitch_scale=1)
ajobs+=("online.learn_g_v=true sim.noise.glitch_rate=0.001 online.qdd_glitch=replace name=gvo_adapt_glitch")
ajobs+=("online.learn_g_v=true sim.noise.glitch_rate=0.001 sim.noise.glitch_scale=1.0 online.qdd_glitch=replace name=gvo_adapt_glitch1")
printf '%s\n' "${ajobs[@]}" | xargs -P "$JOBS" -I{} sh -c \
  "python train/adapt.py predictor=mlp $N agent=noisy pretrained=runs/learn/nol_noisy_mlp {} > /dev/null"
# noise-free, models learned in the run, seed 0, g_v learned online (now adapt's default too): against
# the seed-0 jobs of results/sweep/adapt_seeds/ (g_v fixed)
printf '%s\n' "predictor=mlp seed=0 name=gvo_adapt_clean_mlp_g" "predictor=gp seed=0 name=gvo_adapt_clean_gp_g" | \
  xargs -P "$JOBS" -I{} sh -c 'python train/adapt.py {} figures=false progress=false online.learn_g_v=true > /dev/null'
for n in gvo_adapt_base gvo_adapt_g gvo_adapt_glitch gvo_adapt_glitch1 gvo_adapt_clean_mlp_g gvo_adapt_clean_gp_g; do
  cp "runs/adapt/$n/metrics.json" "results/noisy_online_g_v/adapt_$n.json"
done
for r in nol_noisy_mlp nol_clean_mlp nol3_noisy_mlp gvo_noisy_gp gvo3_noisy_structured; do
  cp "runs/learn/$r/metrics.json" "results/noisy_online_g_v/learn_$r.json"
done
for j in "${jobs[@]}"; do
  n=${j##*name=}
  cp "runs/reach/$n/metrics.json" "results/noisy_online_g_v/reach_$n.json"
done
