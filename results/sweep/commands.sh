#!/usr/bin/env bash
# Regenerates results/sweep/paper_seeds/ and results/sweep/adapt_seeds/ with the default launcher
# (launcher=local: one job per core), then per job its metrics.json and config.yaml (paper: also
# its stages' metrics, <stage>_metrics.json), and each sweep's log. A killed sweep rerun with the
# same command skips the finished jobs.
# paper: the protocol for seeds 0-4 with the mlp, the gp and lwpr; ~6-15 min per mlp/gp job and
# ~40 min per lwpr job on a shared 2-core machine (the mlp and gp jobs ran first, as
# predictor=mlp,gp; lwpr was added to the same sweep a session later: the log shows them skipped).
# adapt: a 0.5 kg payload at 5 s of 25 s, models learned in each job, seeds 0-2, mlp and gp; once
# with g_v fixed (the default when it ran: online.learn_g_v=false), once at today's default.
set -euo pipefail
# agent_backend=eager: these runs were made with the eager agent, paper's default before
# agent_backend=auto (session 17); pinned so that the commands regenerate the committed numbers
cd "$(dirname "$0")/../.."
keep_paper() {  # keep_paper <sweep name> <results folder>: each job's metrics.json, config.yaml, stages' metrics, the log
  local src="runs/paper/$1" out="results/sweep/$2" j d st
  for j in "$src"/predictor=*; do
    d="$out/$(basename "$j")"
    mkdir -p "$d"
    cp "$j/metrics.json" "$j/config.yaml" "$d/"
    for st in learn perceive reach_joint reach_image; do cp "$j/$st/metrics.json" "$d/${st}_metrics.json"; done
  done
  cp "$src/sweep.log" "$out/sweep.log"
}
python train/paper.py -m agent_backend=eager predictor=mlp,gp,lwpr seed=0,1,2,3,4 figures=false progress=false name=s12_paper5
keep_paper s12_paper5 paper_seeds
# the mlp and gp jobs again through Ray (launcher=ray: a local Ray, one CPU per job; session 16),
# to compare with the default launcher's, job by job (README table paper_seeds_ray)
python train/paper.py -m agent_backend=eager predictor=mlp,gp seed=0,1,2,3,4 figures=false progress=false launcher=ray name=s16_paper5_ray
keep_paper s16_paper5_ray paper_seeds_ray
# and through submitit's local executor (launcher=slurm launcher.cluster=local: the SLURM path without
# SLURM; the local executor starts all 10 jobs at once, array_parallelism is a SLURM setting)
python train/paper.py -m agent_backend=eager predictor=mlp,gp seed=0,1,2,3,4 figures=false progress=false launcher=slurm \
  launcher.cluster=local launcher.array_parallelism=2 name=s16_paper5_submitit
keep_paper s16_paper5_submitit paper_seeds_submitit

keep_adapt() {  # keep_adapt <sweep name> <results folder>: each job's metrics.json, config.yaml, the log
  local src="runs/adapt/$1" out="results/sweep/$2" j d
  for j in "$src"/predictor=*; do
    [ -f "$j/metrics.json" ] || continue
    d="$out/$(basename "$j")"
    mkdir -p "$d"
    cp "$j/metrics.json" "$j/config.yaml" "$d/"
  done
  cp "$src/sweep.log" "$out/sweep.log"
}
python train/adapt.py -m predictor=mlp,gp seed=0,1,2 figures=false progress=false online.learn_g_v=false name=s13_adapt3
keep_adapt s13_adapt3 adapt_seeds

# adapt again at its default since g_v learns online too (online.learn_g_v, results/noisy_online_g_v/)
python train/adapt.py -m predictor=mlp,gp seed=0,1,2 figures=false progress=false name=s15_adapt3_g
keep_adapt s15_adapt3_g adapt_seeds_g_v

# the same with the change detector's medians instead of its means (online.change_statistic, session 16)
python train/adapt.py -m predictor=mlp,gp seed=0,1,2 figures=false progress=false online.change_statistic=median \
  name=s16_adapt3_median
keep_adapt s16_adapt3_median adapt_seeds_median
python train/readme_tables.py
