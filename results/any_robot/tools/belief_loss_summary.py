# Summary of a perceive run's trajectory.npz, per arm: RMSE of mu - q from `settle` s on, and when
# |mu - q| (max over joints) first exceeds `lost` rad after it first came below `tracked` rad.
# usage: python results/any_robot/tools/belief_loss_summary.py <perceive run dir> <out.json> [settle=1.0]
import json
import sys

import numpy as np

run, out = sys.argv[1], sys.argv[2]
settle = float(sys.argv[3]) if len(sys.argv) > 3 else 1.0
tracked, lost = 0.01, 0.05
z = np.load(f"{run}/trajectory.npz")
t, err = z["t"], z["mu"] - z["q"]                     # (T,), (T, B, n)
worst = np.abs(err).max(-1)                           # (T, B)
res = {"source": f"{run}/trajectory.npz", "settle_s": settle, "tracked_rad": tracked, "lost_rad": lost,
       "rmse_q_per_arm": [float(np.sqrt((err[t >= settle, b] ** 2).mean())) for b in range(err.shape[1])],
       "first_tracked_s": [], "first_lost_s": [], "first_lost_joint": []}
for b in range(err.shape[1]):
    below = np.nonzero(worst[:, b] < tracked)[0]
    t0 = t[below[0]] if len(below) else None
    after = np.nonzero((t > t0) & (worst[:, b] > lost))[0] if t0 is not None else []
    res["first_tracked_s"].append(None if t0 is None else float(t0))
    res["first_lost_s"].append(float(t[after[0]]) if len(after) else None)
    res["first_lost_joint"].append(int(np.abs(err[after[0], b]).argmax()) if len(after) else None)
json.dump(res, open(out, "w"), indent=1)
print(run, [round(x, 4) for x in res["rmse_q_per_arm"]], res["first_lost_s"])
