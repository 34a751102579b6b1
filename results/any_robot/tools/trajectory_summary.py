# Summary of a reach run's trajectory.npz: per goal, |q - q*| and |mu - q| at whole seconds, and
# the range of |q - q*| over the last 4 s (the wander after arrival).
# usage: python results/any_robot/tools/trajectory_summary.py <reach run dir> <out.json>
import json, sys
import numpy as np
run, out = sys.argv[1], sys.argv[2]
z = np.load(f"{run}/trajectory.npz")
t, e, q, mu = z["t"], z["error"], z["q"], z["mu"]
times = [s for s in range(1, int(round(t[-1])) + 1)]
idx = [int(np.argmin(abs(t - min(s, t[-1])))) for s in times]
late = t >= t[-1] - 4.0
res = {"source": f"{run}/trajectory.npz", "times_s": [float(t[i]) for i in idx],
       "error_at": [[float(e[i, b]) for i in idx] for b in range(e.shape[1])],
       "belief_error_at": [[float(np.linalg.norm(mu[i, b] - q[i, b])) for i in idx] for b in range(e.shape[1])],
       "late_error_min": [float(e[late, b].min()) for b in range(e.shape[1])],
       "late_error_max": [float(e[late, b].max()) for b in range(e.shape[1])],
       "within_tol_at": [int((e[i] < 0.01).sum()) for i in idx]}
json.dump(res, open(out, "w"), indent=1)
print(res["times_s"], res["within_tol_at"])
