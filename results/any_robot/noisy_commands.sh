#!/usr/bin/env bash
# Regenerates results/any_robot/<robot>/reach_noisy_*.json and learn_noisy_structured.json:
# noisy sensors (sim=noisy agent=noisy: 0.01 rad, 0.05 rad/s, 1 px; Huber sensory energies; the
# goal's attractor cruising at no more than the URDF velocity limits, agent.goal_speed_fraction=1;
# encoder precisions raised on stiff bodies by the scaling rule's f_s = (S/S_ref)^(1/4): 20 on the
# default arm, 20.4 on the 3-DOF arm, 22.5 on the UR5, 69 on the Panda: torch_aif/experiments/scaling.py),
# home + 20 random joint goals, 5 s, seed 0, default config otherwise, no file edits per robot:
#   analytic:   the true models
#   structured: g_v=projective h=inertial learned in the run (5 s x 32 arms of exploration under
#               the same noise), online learning on while reaching
# Runs go to runs/reach/ (ignored); a run directory that exists is resumed (a finished run is
# not re-run): delete runs/reach/s12_* to start afresh. ~7-12 min per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in default arm3dof ur5 panda; do
  RO=$(robot_override $robot)
  N="$RO sim=noisy agent=noisy goal.n_random=20 figures=false progress=false online.learn_g_v=false"
  python train/reach.py $N predictor=analytic name=s12_${robot}_noisy_analytic
  python train/reach.py $N g_v=projective h=inertial name=s12_${robot}_noisy_structured
  cp "runs/reach/s12_${robot}_noisy_analytic/metrics.json" "results/any_robot/$robot/reach_noisy_analytic.json"
  cp "runs/reach/s12_${robot}_noisy_structured/metrics.json" "results/any_robot/$robot/reach_noisy_structured.json"
  cp "runs/reach/s12_${robot}_noisy_structured/learn/metrics.json" "results/any_robot/$robot/learn_noisy_structured.json"
done
python train/readme_tables.py
# The Panda with higher encoder precisions (p_q 240, p_qd 200: what an exponent 1/2 in f_s would
# give, capped at the defaults; the rule raises the given 69.27 by f_s = 3.465), README's text:
RO=$(robot_override panda)
N="$RO sim=noisy agent=noisy goal.n_random=20 figures=false progress=false online.learn_g_v=false agent.p_q=69.27 agent.p_qd=69.27"
python train/reach.py $N predictor=analytic name=s12_panda_noisy_analytic_p240
python train/reach.py $N g_v=projective h=inertial name=s12_panda_noisy_structured_p240
cp runs/reach/s12_panda_noisy_analytic_p240/metrics.json results/any_robot/panda/reach_noisy_analytic_p240.json
cp runs/reach/s12_panda_noisy_structured_p240/metrics.json results/any_robot/panda/reach_noisy_structured_p240.json
# session 16: the Panda's learned models under the noise at today's defaults (g_v learned online),
# learned for 10 s instead of 5, or with a 0.1 s smoothing window for the learn stage's qdd targets
N="robot=panda sim=noisy agent=noisy goal.n_random=20 figures=false progress=false g_v=projective h=inertial"
python train/reach.py $N learn.duration=10 name=pd_dur10
python train/reach.py $N learn.qdd_window=0.1 name=pd_w10
for n in dur10 w10; do
  cp runs/reach/pd_$n/metrics.json results/any_robot/panda/reach_noisy_structured_g_$n.json
  cp runs/reach/pd_$n/learn/metrics.json results/any_robot/panda/learn_noisy_structured_g_$n.json
done
# session 17: the learn stage's qdd window for the inertial h, 0.02 s against the default 0.05 s:
# the learn stage alone on every arm (a 0.01 s reach after it), then the Panda's whole protocol
N="sim=noisy agent=noisy goal.n_random=20 figures=false progress=false g_v=projective h=inertial"
for robot in default arm3dof ur5 panda; do
  RO=$(robot_override $robot)
  for w in 0.02 0.05; do
    python train/reach.py $RO $N learn.qdd_window=$w duration=0.01 name=pl_${robot}_$w
    cp runs/reach/pl_${robot}_$w/learn/metrics.json results/any_robot/$robot/learn_noisy_structured_w${w#0.}.json
  done
done
python train/reach.py robot=panda $N learn.qdd_window=0.02 name=pr_0.02
python train/reach.py robot=panda $N learn.qdd_window=0.05 name=pr_0.05
python train/reach.py robot=panda $N learn.qdd_window=0.02 online.learn_g_v=false name=pr_0.02_nog
cp runs/reach/pr_0.02/metrics.json results/any_robot/panda/reach_noisy_structured_g_w02.json
cp runs/reach/pr_0.02/learn/metrics.json results/any_robot/panda/learn_noisy_structured_g_w02.json
cp runs/reach/pr_0.05/metrics.json results/any_robot/panda/reach_noisy_structured_g_w05.json
cp runs/reach/pr_0.05/learn/metrics.json results/any_robot/panda/learn_noisy_structured_g_w05.json
cp runs/reach/pr_0.02_nog/metrics.json results/any_robot/panda/reach_noisy_structured_w02.json
# session 18: the same Panda run for 8 s instead of 5 (g_v online, today's defaults, at e545353),
# and where each goal's error is at every whole second (tools/trajectory_summary.py on its
# trajectory.npz): the misses at 5 s are not late arrivals but a wander of 0.01-0.05 rad after arrival
N="robot=panda sim=noisy agent=noisy goal.n_random=20 figures=false progress=false g_v=projective h=inertial"
python train/reach.py $N duration=8.0 name=pd_8s
cp runs/reach/pd_8s/metrics.json results/any_robot/panda/reach_noisy_structured_g_8s.json
python results/any_robot/tools/trajectory_summary.py runs/reach/pd_8s results/any_robot/panda/reach_noisy_structured_g_8s_trajectory.json
# ... and the same with online learning off, without the integral action, with a 3x faster one
for v in "nol learn_online=false" "ki0 agent.goal_ki=0" "ki3 agent.goal_ki=3"; do
  set -- $v
  python train/reach.py $N duration=8.0 $2 name=pd_8s_$1
  cp runs/reach/pd_8s_$1/metrics.json results/any_robot/panda/reach_noisy_structured_g_8s_$1.json
  python results/any_robot/tools/trajectory_summary.py runs/reach/pd_8s_$1 results/any_robot/panda/reach_noisy_structured_g_8s_$1_trajectory.json
done
