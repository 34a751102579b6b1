"""Smooth hand-written models for the inference tests (no dependence on robot/sim)."""
import torch
from torch import nn


class PlanarCameraGv(nn.Module):
    """g_v of a planar 2-link arm seen by a pinhole camera: smooth and nonlinear, (..., 2) -> (..., 2).

    End-effector p = (l1 c1 + l2 c12, l1 s1 + l2 s12, z0); pixel = f * (px, py) / (z0 + 0.2 px) + c.
    """

    def __init__(self, l1=0.5, l2=0.4, f=500.0, z0=2.0, c=(320.0, 240.0)):
        super().__init__()
        self.l1, self.l2, self.f, self.z0 = l1, l2, f, z0
        self.register_buffer("c", torch.tensor(c, dtype=torch.float64))

    def forward(self, q):
        q1, q2 = q[..., 0], q[..., 1]
        px = self.l1 * torch.cos(q1) + self.l2 * torch.cos(q1 + q2)
        py = self.l1 * torch.sin(q1) + self.l2 * torch.sin(q1 + q2)
        z = self.z0 + 0.2 * px
        return torch.stack([px, py], -1) * (self.f / z).unsqueeze(-1) + self.c.to(q)


class LinearGv(nn.Module):
    """A linear g_v(q) = A q + b (its Jacobian does not depend on q)."""

    def __init__(self):
        super().__init__()
        self.register_buffer("A", torch.tensor([[300.0, -80.0], [50.0, 250.0]], dtype=torch.float64))
        self.register_buffer("b", torch.tensor([320.0, 240.0], dtype=torch.float64))

    def forward(self, q):
        return q @ self.A.to(q).T + self.b.to(q)


class TwoLinkH(nn.Module):
    """Two-link arm dynamics qdd = M(q)^-1 (a - C(q, qd) qd - G(q) - beta qd), cat([a, q, qd]) -> qdd."""

    def __init__(self, a1=0.35, a2=0.08, a3=0.06, g1=4.0, g2=1.2, beta=0.05):
        super().__init__()
        self.a1, self.a2, self.a3, self.g1, self.g2, self.beta = a1, a2, a3, g1, g2, beta

    def forward(self, x):
        a, q, qd = x[..., 0:2], x[..., 2:4], x[..., 4:6]
        c2, s2 = torch.cos(q[..., 1]), torch.sin(q[..., 1])
        m11 = self.a1 + 2 * self.a2 * c2
        m12 = self.a3 + self.a2 * c2
        m22 = self.a3 * torch.ones_like(c2)
        hh = self.a2 * s2
        cq1 = -hh * (2 * qd[..., 0] * qd[..., 1] + qd[..., 1] ** 2)
        cq2 = hh * qd[..., 0] ** 2
        g1 = self.g1 * torch.cos(q[..., 0]) + self.g2 * torch.cos(q[..., 0] + q[..., 1])
        g2 = self.g2 * torch.cos(q[..., 0] + q[..., 1])
        r1 = a[..., 0] - cq1 - g1 - self.beta * qd[..., 0]
        r2 = a[..., 1] - cq2 - g2 - self.beta * qd[..., 1]
        det = m11 * m22 - m12 * m12
        return torch.stack([(m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det], -1)


def tanh_mlp(d_in, d_out, hidden=16, seed=0, dtype=torch.float64):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                        nn.Linear(hidden, d_out))
    return net.to(dtype)


class Planar3Gv(nn.Module):
    """A redundant g_v: the end-effector of a planar 3-link arm, 100 px per metre, (..., 3) -> (..., 2)."""

    def __init__(self, lengths=(0.5, 0.4, 0.3)):
        super().__init__()
        self.lengths = lengths

    def forward(self, q):
        c = torch.cumsum(q, -1)
        x = sum(l * torch.cos(c[..., k]) for k, l in enumerate(self.lengths))
        y = sum(l * torch.sin(c[..., k]) for k, l in enumerate(self.lengths))
        return 100.0 * torch.stack([x, y], -1) + 200.0


class UnitInertiaH(nn.Module):
    """qdd = a - beta qd (unit inertia, no gravity): cat([a, q, qd]) (..., 3n) -> (..., n)."""

    def __init__(self, n, beta=0.5):
        super().__init__()
        self.n, self.beta = n, beta

    def forward(self, x):
        n = self.n
        return x[..., :n] - self.beta * x[..., 2 * n:3 * n]
