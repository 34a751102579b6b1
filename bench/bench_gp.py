"""Speed (and optionally learning) benchmark of the online GP predictor.

    python bench/bench_gp.py                  # speed table, d_in=6, d_out=2, m = 250/500/1000
    python bench/bench_gp.py --sizes 250 500  # fewer sizes
    python bench/bench_gp.py --learning       # + nMSE learning curves on g_v / h stand-ins

Speed: per support size ``m`` the predictor is filled with ``m`` points of a smooth 6-D function,
then timed (float64, CPU, ``--threads`` threads, median of repeats):

* ``update/sample``: one ``update`` call per streamed sample (the agent's loop), new samples from
  the same distribution with the default insertion rule (``ins%`` of them were inserted), and the
  worst case where every sample is inserted (thresholds 0: bordering update + amortised eviction);
* ``fwd+jac``: ``torch.func.jacrev(model)(x)`` at batch 1, the cached-mean fast path;
* ``gpytorch``: the same support set and hyper-parameters in a GPyTorch ``ExactGP`` (eval mode,
  default settings), ``likelihood(model(x))`` -> mean and variance, Jacobian of the mean by
  autograd: GPyTorch's default predictive path with gradients; and its mean-only path
  (``model(x).mean``). Ratios are measured in the same run.

Learning (``--learning``): no simulator is available yet to this script, so closed-form stand-ins
for the robot tasks are used: ``g_v`` = a 2-link planar arm (links 0.3 m, 0.25 m) seen by a
pinhole camera (2 angles -> 2 pixels), ``h`` = that arm's forward dynamics with gravity and
viscous damping (x = (a, q, qd) in R^6 -> qdd in R^2), both streamed along smooth multi-sine
trajectories (10 ms apart, exact targets) and scored on a held-out trajectory (another seed).
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings

import gpytorch
import torch

from torch_aif.learners.gp import GPPredictor, gpytorch_exact_reference

D = torch.float64


def smooth6(x):
    """A smooth test map R^6 -> R^2."""
    return torch.stack([torch.sin(x[..., 0] + 0.5 * x[..., 1]) * torch.cos(x[..., 2]) + 0.1 * x[..., 3],
                        torch.cos(x[..., 4] - x[..., 5]) + 0.2 * x[..., 0] * x[..., 2]], -1)


def timeit(fn, reps=200, warm=20):
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def filled(m, gen):
    """A GPPredictor holding exactly ``m`` support points (refit once on them)."""
    p = GPPredictor(6, 2, max_support=m, var_threshold=0.0, err_threshold=0.0, refit_every=0,
                    warmup=m).double()
    x = torch.randn(m, 6, generator=gen, dtype=D)
    p.update(x, smooth6(x))
    p.refit(30)
    p.var_threshold, p.err_threshold = 1.0, 3.0  # default insertion rule from here on
    return p


def speed(sizes, threads, reps):
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    rows, notes = [], []
    for m in sizes:
        p = filled(m, gen)
        # --- update per sample, default rule (new samples from the same distribution)
        xs = torch.randn(reps, 6, generator=gen, dtype=D)
        ys = smooth6(xs)
        n0 = int(p.n_inserted)
        t = time.perf_counter()
        for i in range(reps):
            p.update(xs[i], ys[i])
        t_upd = (time.perf_counter() - t) / reps
        ins = (int(p.n_inserted) - n0) / reps
        # --- worst case: every sample inserted (bordering + amortised eviction)
        p.var_threshold, p.err_threshold = 0.0, 0.0
        xw = torch.randn(reps, 6, generator=gen, dtype=D)
        yw = smooth6(xw)
        t = time.perf_counter()
        for i in range(reps):
            p.update(xw[i], yw[i])
        t_ins = (time.perf_counter() - t) / reps
        p.var_threshold, p.err_threshold = 1.0, 3.0
        # --- forward + Jacobian at batch 1
        x1 = torch.randn(6, generator=gen, dtype=D)
        jac = torch.func.jacrev(p)
        t_fwd = timeit(lambda: p(x1), reps)
        t_jac = timeit(lambda: jac(x1), reps)
        # --- GPyTorch default predictive path with gradients on the same data
        model, lik = gpytorch_exact_reference(p)
        xn1 = ((x1 - p.x_norm.mean) / p.x_norm.std)

        def gp_full():
            x = xn1.clone().requires_grad_(True)
            pred = lik(model(x.expand(2, 1, 6)))
            mean, var = pred.mean, pred.variance
            J = torch.stack([torch.autograd.grad(mean[j, 0], x, retain_graph=True)[0]
                             for j in range(2)])
            return J, var

        def gp_mean():
            x = xn1.clone().requires_grad_(True)
            mean = model(x.expand(2, 1, 6)).mean
            return torch.stack([torch.autograd.grad(mean[j, 0], x, retain_graph=True)[0]
                                for j in range(2)])

        greps = max(10, reps // 10)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t_gfull = timeit(gp_full, greps, warm=3)
            t_gmean = timeit(gp_mean, greps, warm=3)
        if any("CG terminated" in str(c.message) for c in caught):
            notes.append(f"m={m}: GPyTorch's default path used CG (above 800 points) and warned "
                         f"that CG did not converge")
        # agreement of the Jacobians (normalised units -> output units); GPyTorch's default
        # switches from Cholesky to CG above 800 points, so compare with Cholesky forced
        with torch.no_grad():
            scale = p.y_norm.std[:, None] / p.x_norm.std[None, :]
        model, lik = gpytorch_exact_reference(p)
        with gpytorch.settings.max_cholesky_size(10 ** 6):
            err = (jac(x1) - gp_mean() * scale).abs().max().item()
        rows.append((m, t_upd, ins, t_ins, t_fwd, t_jac, t_gfull, t_gmean, err))
    print(f"\nGPPredictor speed, d_in=6, d_out=2, float64, CPU, {threads} thread(s), "
          f"{reps} streamed samples / repeats")
    hdr = ("   m | update/sample  ins% | update/sample (all inserted) | fwd     | fwd+jac | "
           "gpytorch default pred+jac | ratio | gpytorch mean+jac | ratio | max|dJ| vs gpytorch (Cholesky)")
    print(hdr)
    print("-" * len(hdr))
    for m, t_upd, ins, t_ins, t_fwd, t_jac, t_gfull, t_gmean, err in rows:
        print(f"{m:4d} | {t_upd * 1e3:9.3f} ms {100 * ins:5.1f} | {t_ins * 1e3:24.3f} ms | "
              f"{t_fwd * 1e3:.3f} ms | {t_jac * 1e3:.3f} ms | {t_gfull * 1e3:22.2f} ms | "
              f"{t_gfull / t_jac:5.0f} | {t_gmean * 1e3:14.2f} ms | {t_gmean / t_jac:5.0f} | "
              f"{err:.1e}")
    for note in notes:
        print("note:", note)


# ---------------------------------------------------------------------- learning stand-ins
def multisine(T, n, seed, dt=0.01, k=3):
    """``n`` smooth signals and their time derivatives ``(T, n)`` each: sums of ``k`` sines."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T, dtype=D)[:, None] * dt
    f = 0.05 + 0.5 * torch.rand(k, n, generator=g, dtype=D)
    ph = 2 * math.pi * torch.rand(k, n, generator=g, dtype=D)
    A = torch.rand(k, n, generator=g, dtype=D) / k
    s = sum(A[i] * torch.sin(2 * math.pi * f[i] * t + ph[i]) for i in range(k))
    ds = sum(A[i] * 2 * math.pi * f[i] * torch.cos(2 * math.pi * f[i] * t + ph[i]) for i in range(k))
    return s, ds


def camera_2link(q):
    """Pixels of the end effector of a 2-link planar arm seen by a pinhole camera."""
    l1, l2 = 0.3, 0.25
    px = l1 * torch.cos(q[..., 0]) + l2 * torch.cos(q[..., 0] + q[..., 1])
    py = l1 * torch.sin(q[..., 0]) + l2 * torch.sin(q[..., 0] + q[..., 1])
    z = 1.0 + 0.3 * py
    return torch.stack([320 + 600 * px / z, 240 + 600 * (py - 0.1) / z], -1)


def dynamics_2link(a, q, qd):
    """qdd = M(q)^-1 (a - C(q, qd) qd - G(q) - beta qd), planar 2-link arm in a vertical plane."""
    m1, m2, l1, lc1, lc2, i1, i2, g, beta = 1.0, 0.8, 0.3, 0.15, 0.12, 0.01, 0.008, 9.81, 0.1
    c2, s2 = torch.cos(q[..., 1]), torch.sin(q[..., 1])
    m11 = m1 * lc1 ** 2 + m2 * (l1 ** 2 + lc2 ** 2 + 2 * l1 * lc2 * c2) + i1 + i2
    m12 = m2 * (lc2 ** 2 + l1 * lc2 * c2) + i2
    m22 = m2 * lc2 ** 2 + i2
    h = m2 * l1 * lc2 * s2
    c1 = -h * (2 * qd[..., 0] * qd[..., 1] + qd[..., 1] ** 2)
    cc2 = h * qd[..., 0] ** 2
    g1 = (m1 * lc1 + m2 * l1) * g * torch.cos(q[..., 0]) + m2 * lc2 * g * torch.cos(q[..., 0] + q[..., 1])
    g2 = m2 * lc2 * g * torch.cos(q[..., 0] + q[..., 1])
    r1 = a[..., 0] - c1 - g1 - beta * qd[..., 0]
    r2 = a[..., 1] - cc2 - g2 - beta * qd[..., 1]
    det = m11 * m22 - m12 ** 2
    return torch.stack([(m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det], -1)


def task(name, T, seed):
    scale, offset = torch.tensor([1.5, 1.2], dtype=D), torch.tensor([0.3, 1.2], dtype=D)
    if name == "g_v":
        s, _ = multisine(T, 2, seed)
        q = s * scale + offset
        return q, camera_2link(q)
    s, ds = multisine(T, 4, seed)
    q, qd = s[:, :2] * scale + offset, ds[:, :2] * scale
    a = s[:, 2:] * torch.tensor([6.0, 3.0], dtype=D) + torch.tensor([3.0, 1.0], dtype=D)
    return torch.cat([a, q, qd], -1), dynamics_2link(a, q, qd)


def learning(threads, runs, n=20_000, chunk=100):
    """``runs``: list of ``(task, relative noise std, options)``."""
    torch.set_num_threads(threads)
    print("\nLearning on closed-form stand-ins (10 ms multi-sine stream in chunks of 100, "
          "held-out trajectory of 3000 samples with exact targets, nMSE max over outputs; "
          "noise = training-target noise std / target std)")
    print("task | noise | options | nMSE@1k | nMSE@5k | nMSE@20k | support | inserted | refits | "
          "time/sample")
    for name, noise, opts in runs:
        x, y = task(name, n, seed=1)
        xt, yt = task(name, 3000, seed=7)
        gen = torch.Generator().manual_seed(3)
        y = y + noise * y.std(0) * torch.randn(y.shape, generator=gen, dtype=D)
        p = GPPredictor(x.shape[-1], y.shape[-1], **opts).double()
        res = {}
        t = time.perf_counter()
        for i in range(0, n, chunk):
            p.update(x[i:i + chunk], y[i:i + chunk])
            if i + chunk in (1000, 5000, n):
                with torch.no_grad():
                    res[i + chunk] = (((p(xt) - yt) ** 2).mean(0) / yt.var(0)).max().item()
        dt = (time.perf_counter() - t) / n
        print(f"{name:4s} | {noise:g} | {opts} | {res[1000]:.1e} | {res[5000]:.1e} | {res[n]:.1e} | "
              f"{int(p.n_support)} | {int(p.n_inserted)} | {int(p.n_refits)} | {dt * 1e3:.2f} ms")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[250, 500, 1000])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--learning", action="store_true")
    args = ap.parse_args()
    speed(args.sizes, args.threads, args.reps)
    if args.learning:
        learning(args.threads, [("g_v", 0.0, dict()), ("h", 0.0, dict()), ("h", 0.01, dict())])


if __name__ == "__main__":
    main()
