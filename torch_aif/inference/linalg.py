"""Small symmetric positive-definite solves, written so ``torch.compile`` can fuse them.

The agent solves one tiny SPD system per step and batch element: the damped Gauss-Newton normal
equations ``(J^T J + lambda I) delta = g`` of the direct action path (``n x n``, ``n`` = joints)
and the damped pseudo-inverse of the image Jacobian (``d_v x d_v``, ``d_v = 2``). At these sizes
``torch.linalg.solve`` is an opaque LAPACK call with an error check (a host sync) that Inductor
cannot fuse: it was ~15-20 % of a compiled batch-1 step (``docs/perf_notes.md``). For a small
static size the Cholesky factorization unrolled over the matrix entries is a few dozen
element-wise ops on ``(...)``-shaped tensors, which Inductor fuses into one loop; it is also
cheaper than batched LAPACK at large batch.
"""
from __future__ import annotations

import torch

Tensor = torch.Tensor

#: largest size solved by the unrolled Cholesky; larger systems use torch.linalg's Cholesky
UNROLL_MAX = 6


def spd_solve(A: Tensor, b: Tensor) -> Tensor:
    """Solve ``A x = b`` for symmetric positive-definite ``A (..., n, n)``, ``b (..., n)`` -> ``x (..., n)``.

    ``A = L L^T`` (Cholesky), then ``L y = b`` (forward substitution) and ``L^T x = y`` (back
    substitution):

        L_jj = sqrt(A_jj - sum_{k<j} L_jk^2),   L_ij = (A_ij - sum_{k<j} L_ik L_jk) / L_jj  (i > j)
        y_i  = (b_i - sum_{k<i} L_ik y_k) / L_ii,   x_i = (y_i - sum_{k>i} L_ki x_k) / L_ii.

    For ``n <= UNROLL_MAX`` these loops run over the static size in Python (no data-dependent
    branch, no host sync); only the lower triangle of ``A`` is read (larger ``n``: its symmetric
    part). A matrix that is not
    positive definite gives non-finite entries in ``x`` (the square root of a negative pivot)
    instead of an exception, so a compiled step never syncs; the agent's divergence check flags
    such a batch element. Larger ``n`` uses ``torch.linalg.cholesky_ex`` and
    ``torch.cholesky_solve`` (same NaN behaviour). Differentiable (autograd, ``torch.func``).
    """
    n = A.shape[-1]
    if A.shape[-2] != n or b.shape[-1] != n:
        raise ValueError(f"spd_solve: A must be (..., n, n) and b (..., n), got {tuple(A.shape)} "
                         f"and {tuple(b.shape)}")
    if n > UNROLL_MAX:
        # symmetrized first: torch's Cholesky backward assumes symmetric perturbations
        L, info = torch.linalg.cholesky_ex(0.5 * (A + A.mT))
        bad = (info != 0)[..., None, None]
        L = torch.where(bad, torch.full_like(L, float("nan")), L)
        return torch.cholesky_solve(b.unsqueeze(-1), L).squeeze(-1)
    return unrolled_spd_solve(A, b, torch.sqrt, lambda xs: torch.stack(xs, dim=-1))


def unrolled_spd_solve(A, b, sqrt, stack):
    """The unrolled Cholesky solve of :func:`spd_solve` for any array type with ``[..., i, j]``
    indexing and arithmetic: ``sqrt(t)`` and ``stack(list) -> (..., n)`` are that library's
    (``bench/bench_agent_jax.py`` runs the same code on JAX arrays). No size checks."""
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[..., j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = sqrt(s)
        for i in range(j + 1, n):
            s = A[..., i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    y = [None] * n
    for i in range(n):
        s = b[..., i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return stack(x)
