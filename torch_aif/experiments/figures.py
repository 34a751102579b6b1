"""The paper's figures (matplotlib, Agg backend), drawn from numpy arrays of a run.

* :func:`fig3_exploration`  end-effector path in 3-D and in the image (paper Fig. 3)
* :func:`fig4_perception`   beliefs mu, mu1, mu2 against q, qd, qdd per joint (paper Fig. 4)
* :func:`fig5_predictions`  learned h (and g_v) against the truth on a held-out trajectory (Fig. 5)
* :func:`fig6_reach`        reaching: q and goal, latent dynamics, h vs qdd, action and F (Fig. 6)
* :func:`fig_adapt`         h error on recent samples and reach error around the payload change

Every function returns a ``matplotlib.figure.Figure``; :meth:`Run.figure` saves and logs it.
Arrays are time-major: ``t (T,)``, per-joint series ``(T, n)``.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _np(x):
    try:
        import torch
        if torch.is_tensor(x):
            return x.detach().cpu().numpy()
    except ImportError:
        pass
    return np.asarray(x)


def fig3_exploration(p_ee, v, visible, width: int, height: int, title: str = ""):
    """``p_ee (T, 3)`` world positions, ``v (T, 2)`` pixels, ``visible (T,)``."""
    p_ee, v, visible = _np(p_ee), _np(v), _np(visible).astype(bool)
    fig = plt.figure(figsize=(10, 4.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(p_ee[:, 0], p_ee[:, 1], p_ee[:, 2], lw=0.6)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title("end-effector, world")
    ax2 = fig.add_subplot(1, 2, 2)
    vv = np.where(visible[:, None], v, np.nan)
    ax2.plot(vv[:, 0], vv[:, 1], lw=0.6)
    ax2.set_xlim(0, width), ax2.set_ylim(height, 0)
    ax2.set_aspect("equal")
    ax2.set_xlabel("u [px]"), ax2.set_ylabel("v [px]")
    ax2.set_title(f"end-effector, image ({100 * visible.mean():.0f}% visible)")
    fig.suptitle(title or "Fig. 3: exploration with the Matsuoka oscillator")
    fig.tight_layout()
    return fig


def fig4_perception(t, q, qd, qdd, mu, mu1, mu2, title: str = ""):
    """Rows: order 0, 1, 2; columns: joints. Truth solid, belief dashed."""
    t, series = _np(t), [(_np(q), _np(mu), "q [rad]"), (_np(qd), _np(mu1), "qd [rad/s]"),
                         (_np(qdd), _np(mu2), "qdd [rad/s^2]")]
    n = series[0][0].shape[-1]
    fig, axes = plt.subplots(3, n, figsize=(4.5 * n, 7), sharex=True, squeeze=False)
    for r, (truth, belief, label) in enumerate(series):
        for j in range(n):
            ax = axes[r, j]
            ax.plot(t, truth[:, j], "k-", lw=1.0, label="true")
            ax.plot(t, belief[:, j], "C1--", lw=1.0, label="belief")
            if r == 0:
                ax.set_title(f"joint {j}")
            if j == 0:
                ax.set_ylabel(label)
            if r == 2:
                ax.set_xlabel("t [s]")
            lo, hi = np.nanpercentile(truth[:, j], [1, 99])
            pad = 0.5 * (hi - lo) + 1e-6
            ax.set_ylim(lo - pad, hi + pad)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title or "Fig. 4: perception without action (mu, mu', mu'' vs q, qd, qdd)")
    fig.tight_layout()
    return fig


def fig5_predictions(t, qdd_true, preds: dict, v_true=None, v_preds: dict | None = None, title: str = ""):
    """``preds``: name -> predicted qdd ``(T, n)``; optional pixel predictions ``(T, 2)``."""
    t, qdd_true = _np(t), _np(qdd_true)
    n = qdd_true.shape[-1]
    rows = 2 if v_preds else 1
    fig, axes = plt.subplots(rows, max(n, 2), figsize=(5 * max(n, 2), 3.3 * rows), squeeze=False)
    for j in range(n):
        ax = axes[0, j]
        ax.plot(t, qdd_true[:, j], "k-", lw=1.2, label="true qdd")
        for i, (name, p) in enumerate(preds.items()):
            ax.plot(t, _np(p)[:, j], f"C{i}--", lw=0.9, label=f"h ({name})")
        ax.set_title(f"joint {j}: qdd [rad/s^2]"), ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    if v_preds:
        v_true = _np(v_true)
        for c in range(2):
            ax = axes[1, c]
            ax.plot(t, v_true[:, c], "k-", lw=1.2, label="true v")
            for i, (name, p) in enumerate(v_preds.items()):
                ax.plot(t, _np(p)[:, c], f"C{i}--", lw=0.9, label=f"g_v ({name})")
            ax.set_title(f"pixel {'uv'[c]} [px]"), ax.set_xlabel("t [s]")
        axes[1, 0].legend(fontsize=8)
    fig.suptitle(title or "Fig. 5: learned models on a held-out trajectory")
    fig.tight_layout()
    return fig


def fig6_reach(t, q, mu, mu1, mu2, qdd, h_pred, a, F, goal_q=None, title: str = ""):
    """(a) q and the goal, (b) latent mu, mu', mu'', (c) qdd vs h, (d) action and F."""
    t, q, mu, mu1, mu2, qdd, h_pred, a, F = map(_np, (t, q, mu, mu1, mu2, qdd, h_pred, a, F))
    n = q.shape[-1]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ax = axes[0, 0]
    for j in range(n):
        ax.plot(t, q[:, j], f"C{j}-", label=f"q[{j}]")
        if goal_q is not None:
            g = _np(goal_q)
            g = g[:, j] if g.ndim == 2 else np.full_like(t, g[j])
            ax.plot(t, g, f"C{j}:", label=f"q*[{j}]")
    ax.set_title("(a) joint angles and goal [rad]"), ax.legend(fontsize=8)
    ax = axes[0, 1]
    for j in range(n):
        ax.plot(t, mu[:, j], f"C{j}-", label=f"mu[{j}]")
        ax.plot(t, mu1[:, j], f"C{j}--", label=f"mu'[{j}]")
    ax.set_title("(b) beliefs mu (solid), mu' (dashed)"), ax.legend(fontsize=8)
    ax = axes[1, 0]
    for j in range(n):
        ax.plot(t, qdd[:, j], f"C{j}-", lw=1.0, label=f"qdd[{j}]")
        ax.plot(t, h_pred[:, j], f"C{j}--", lw=1.0, label=f"h[{j}]")
        ax.plot(t, mu2[:, j], f"C{j}:", lw=1.0, label=f"mu''[{j}]")
    lo, hi = np.nanpercentile(np.concatenate([qdd.ravel(), h_pred.ravel()]), [1, 99])
    pad = 0.3 * (hi - lo) + 1e-6
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_title("(c) qdd, h(a, mu, mu'), mu'' [rad/s^2]"), ax.legend(fontsize=7, ncol=2), ax.set_xlabel("t [s]")
    ax = axes[1, 1]
    for j in range(n):
        ax.plot(t, a[:, j], f"C{j}-", label=f"a[{j}] [N m]")
    ax.set_xlabel("t [s]")
    ax2 = ax.twinx()
    ax2.semilogy(t, np.maximum(F, 1e-12), "k-", lw=0.8, alpha=0.6, label="F")
    ax.set_title("(d) action (colour) and free energy F (black, log)"), ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(title or "Fig. 6: active inference reaching")
    fig.tight_layout()
    return fig


def fig_adapt(t_err, h_err, t, reach_err, attach_at: float, pre_level: float | None = None, factor: float = 1.5,
              title: str = ""):
    """h prediction error on recent samples and the joint error, payload change marked."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax = axes[0]
    ax.semilogy(_np(t_err), np.maximum(_np(h_err), 1e-12), "C0-")
    if pre_level is not None and np.isfinite(pre_level):
        ax.axhline(pre_level * factor, color="C2", ls=":", label=f"{factor}x pre-payload level")
        ax.legend(fontsize=8)
    ax.axvline(attach_at, color="r", ls="--")
    ax.set_ylabel("h nMSE (recent samples)")
    ax = axes[1]
    ax.semilogy(_np(t), np.maximum(_np(reach_err), 1e-6), "C1-")
    ax.axvline(attach_at, color="r", ls="--", label="payload attached")
    ax.set_ylabel("|q - q*| [rad]"), ax.set_xlabel("t [s]"), ax.legend(fontsize=8)
    fig.suptitle(title or "Adaptation: payload attached mid-run, h learned online")
    fig.tight_layout()
    return fig
