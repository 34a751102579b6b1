#!/usr/bin/env bash
# Regenerates results/paper_head/: the paper command (the README's first command, seed 0) with
# the gp and the mlp, one run after the other, alone on the 2-core machine:
#   cold/   paper's default agent_backend=auto (the compiled agent step) with an empty Inductor
#           cache (a fresh TORCHINDUCTOR_CACHE_DIR): what the first run on a machine costs;
#   ./      the same again, with the cache the cold run left (every later run; the same numbers);
#   eager/  agent_backend=eager, the readable agent (the default before session 17).
# The README's paper_head and paper_backend tables come from these files. The kept compiled runs
# were made at 3977f9a, the eager ones at a2da494 (the eager path is the same code at both).
set -euo pipefail
cd "$(dirname "$0")/../.."
keep() {  # keep <run name> <folder> <kind>: the run's metrics and its stages' metrics
  local src="runs/paper/$1" dst="results/paper_head/$2" st
  mkdir -p "$dst"
  cp "$src/metrics.json" "$dst/paper_$3.json"
  for st in learn perceive reach_joint reach_image; do cp "$src/$st/metrics.json" "$dst/paper_$3_$st.json"; done
}
for kind in gp mlp; do
  cache="$(mktemp -d)"
  TORCHINDUCTOR_CACHE_DIR="$cache" python train/paper.py predictor=$kind name=head_${kind}_cold
  keep head_${kind}_cold cold $kind
  TORCHINDUCTOR_CACHE_DIR="$cache" python train/paper.py predictor=$kind name=head_${kind}
  keep head_${kind} . $kind
done
for kind in gp mlp; do
  python train/paper.py predictor=$kind agent_backend=eager name=head_${kind}_eager
  keep head_${kind}_eager eager $kind
done
python train/readme_tables.py
