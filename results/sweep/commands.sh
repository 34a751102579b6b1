#!/usr/bin/env bash
# Regenerates results/sweep/paper_seeds/: the paper protocol for seeds 0-4 with the mlp and the gp
# (the default launcher, launcher=local: one job per core), then per job its metrics.json,
# config.yaml and its stages' metrics (<stage>_metrics.json), and the sweep's log. A killed sweep
# rerun with the same command skips the finished jobs. ~6-15 min per job on a shared 2-core machine.
# (lwpr, the third of issue 12's predictors, was started and stopped in the committed sweep: add
# it with predictor=mlp,gp,lwpr.)
set -euo pipefail
cd "$(dirname "$0")/../.."
python train/paper.py -m predictor=mlp,gp seed=0,1,2,3,4 figures=false progress=false name=s12_paper5
src=runs/paper/s12_paper5 out=results/sweep/paper_seeds
for j in "$src"/predictor=*; do
  d="$out/$(basename "$j")"
  mkdir -p "$d"
  cp "$j/metrics.json" "$j/config.yaml" "$d/"
  for st in learn perceive reach_joint reach_image; do cp "$j/$st/metrics.json" "$d/${st}_metrics.json"; done
done
cp "$src/sweep.log" "$out/sweep.log"
python train/readme_tables.py
