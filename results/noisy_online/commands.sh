#!/usr/bin/env bash
# Regenerates results/noisy_online/default/*.json (issue 14: online learning with noisy sensors).
# Default arm, seed 0, sim=noisy agent=noisy (0.01 rad, 0.05 rad/s, 1 px), the home goal + 10
# random joint goals, 5 s (one run 10 s). Runs go to runs/ (ignored); the metrics are copied here.
set -euo pipefail
cd "$(dirname "$0")/../.."
N="sim=noisy progress=false"
L="learn.duration=5 learn.eval_period=1.0 learn.heldout_duration=3.0"
python train/learn.py predictor=gp $N $L learn.qdd_target=finite_difference name=noisy_gp
python train/learn.py predictor=gp $N $L learn.qdd_target=smoothed name=noisy_gp_sm
python train/learn.py predictor=mlp $N $L learn.qdd_target=smoothed name=noisy_mlp_sm
# the rows measured before the goal's integral action existed: agent.goal_ki=0 reproduces them
# online.lr=null: the MLP's own rate while acting, as when these rows were made (reach's default is
# now 1e-3, results/noisy_online_lr/); the MLP rows still differ at HEAD: its learn defaults changed since
R="agent=noisy goal.n_random=10 figures=false agent.goal_ki=0 online.lr=null online.learn_g_v=false"
python train/reach.py predictor=analytic $N $R name=noisy_analytic
python train/reach.py predictor=gp $N $R pretrained=runs/learn/noisy_gp learn_online=false name=noisy_gp_off
python train/reach.py predictor=gp $N $R pretrained=runs/learn/noisy_gp online.qdd_target=finite_difference name=noisy_gp_fd
python train/reach.py predictor=gp $N $R pretrained=runs/learn/noisy_gp online.qdd_target=smoothed name=noisy_gp_smooth
python train/reach.py predictor=gp $N $R pretrained=runs/learn/noisy_gp_sm learn_online=false name=noisy_gp_sm_off
python train/reach.py predictor=gp $N $R pretrained=runs/learn/noisy_gp_sm online.qdd_target=smoothed name=noisy_gp_sm_smooth
python train/reach.py predictor=mlp $N $R pretrained=runs/learn/noisy_mlp_sm learn_online=false name=noisy_mlp_sm_off
python train/reach.py predictor=mlp $N $R pretrained=runs/learn/noisy_mlp_sm online.qdd_target=finite_difference name=noisy_mlp_sm_fd
python train/reach.py predictor=mlp $N $R pretrained=runs/learn/noisy_mlp_sm online.qdd_target=smoothed name=noisy_mlp_sm
python train/reach.py predictor=mlp $N $R pretrained=runs/learn/noisy_mlp_sm online.qdd_target=smoothed duration=10 name=noisy_mlp_sm_long10
python train/adapt.py predictor=mlp $N agent=noisy agent.goal_ki=0 online.learn_g_v=false pretrained=runs/learn/noisy_mlp_sm online.qdd_target=smoothed name=noisy_mlp_sm
python train/adapt.py predictor=mlp $N agent=noisy agent.goal_ki=0 online.learn_g_v=false pretrained=runs/learn/noisy_mlp_sm online.qdd_target=finite_difference name=noisy_mlp_fd
# the default agent: integral action of the joint goal (agent.goal_ki=1, band 0.15 rad)
R="agent=noisy goal.n_random=10 figures=false online.lr=null online.learn_g_v=false"
python train/reach.py predictor=gp $N $R pretrained=runs/learn/noisy_gp_sm name=noisy_gp_sm_ki
python train/reach.py predictor=mlp $N $R pretrained=runs/learn/noisy_mlp_sm name=noisy_mlp_sm_ki15
mkdir -p results/noisy_online/default
for r in learn/noisy_gp learn/noisy_gp_sm learn/noisy_mlp_sm reach/noisy_analytic reach/noisy_gp_off reach/noisy_gp_fd \
         reach/noisy_gp_smooth reach/noisy_gp_sm_off reach/noisy_gp_sm_smooth reach/noisy_mlp_sm_off reach/noisy_mlp_sm_fd \
         reach/noisy_mlp_sm reach/noisy_mlp_sm_long10 adapt/noisy_mlp_sm adapt/noisy_mlp_fd \
         reach/noisy_gp_sm_ki reach/noisy_mlp_sm_ki15; do
  cp "runs/$r/metrics.json" "results/noisy_online/default/${r//\//_}.json"
done
