"""``h`` by online inertial-parameter regression: the URDF's kinematic tree is known, its masses,
centres of mass, inertias and joint damping are learned from the stream.

THE MODEL
---------
Rigid-body inverse dynamics is linear in each body's 10 standard inertial parameters
``theta_k = (m, m c, I_o)`` and in the viscous damping ``beta`` (Atkeson, An and Hollerbach,
"Estimation of inertial parameters of manipulator loads and links", IJRR 1986):

    a = M(q) qdd + C(q, qd) qd + G(q) + beta qd = Y(q, qd, qdd) theta + diag(qd) beta

with the regressor ``Y (n, n, 10)`` built from the kinematics only
(:meth:`torch_aif.robot.Arm.inertial_regressor`). The predictor keeps a kinematics-only copy of
the arm (its inertial parameters and damping set to zero, so nothing of the true body leaks in),
and estimates ``phi = (theta (n, 10), beta (n))``, ``P = 11 n`` numbers, by recursive weighted
least squares on the torque residual:

    A <- lambda^N A + sum_rows Yw^T Yw,   b <- lambda^N b + sum_rows Yw^T aw
    phi = (A + R)^-1 (b + R phi_0),  R = ridge * diag(A_pp + 1e-6 mean_p A_pp)

(``Yw = W [Y, diag(qd)]``, ``aw = W a``, ``W = diag(1 / effort_limit)`` so that every joint's
torque counts relative to its range; ``lambda = forgetting`` per sample, 1 = none). The normal
equations are float64 whatever the module's dtype. The prior ``phi_0`` is a point mass of
``prior_mass`` kg at each body's origin with the inertia of a sphere of radius ``prior_radius``
and no damping; ``R`` is a ridge relative to each parameter's own information (default 1e-6,
scale-free in the parameters' different units), so the prior only fixes the directions the data
do not excite (combinations that no motion of the chain can reveal leave
``M`` and the bias unchanged; those a poor exploration misses stay at the prior).

Prediction (paper Eq. 22 with the estimate):
``qdd = (M_phi(q) + armature I)^-1 (a - C_phi(q, qd) qd - G_phi(q) - beta qd)``, ``x = cat([a, q, qd])
(..., 3n) -> (..., n)``, smooth in ``x`` to any order (LU solve: the estimate's ``M`` need not
be positive definite before the data excite every direction). Its input Jacobian, which the agent
asks for every step, is analytic (:meth:`torch_aif.robot.Arm.forward_dynamics_with`,
``jacobian=True``: ``M^-1 [1, -dID/dq, -(dID/dqd + diag beta)]`` from the RNEA's derivatives),
and autograd uses it (:class:`_KnownJacobian`) instead of pulling each output back through the
dynamics' graph: forward + Jacobian at batch 1 ~0.4x the time of plain autograd
(``bench/bench_inertial_stream.py``). The agent's belief update needs only one product
``g^T d qdd / dx`` per step, which the predictor gives with the prediction, from the same
kinematic pass and without autograd (:class:`~torch_aif.learners.base.KnownInputVJP`:
``lam = (M_phi + armature 1)^-T g``, ``(lam, -lam^T dID/dq, -(lam^T dID/dqd + beta lam))``,
:meth:`torch_aif.robot.Arm.forward_dynamics_with_vjp`). The agent's Gauss-Newton action step
needs only ``dh/da = (M_phi + armature I)^-1``, which the predictor gives with the prediction
(:class:`~torch_aif.learners.base.KnownActionJacobian`: one LU solve with the right-hand sides
``[a - b_phi - beta qd, I]``, no derivative of the dynamics at all).

``forget_samples`` (a change of the body, detected by the change detector) makes the current
estimate the prior mean and scales ``A`` and ``b`` by ``forget_factor`` (default 0): the new
body is learned from the next few hundred samples. With ``prior_rows > 0`` (default 0) the old
estimate is then held by a prior of fixed strength, ``prior_rows`` old samples' worth of
information per parameter (``R += prior_rows diag(A_old) / rows_old``), so that the directions
the new samples barely excite (an arm holding its goals excites gravity, hardly inertia) stay
where they were. Measured both ways: on the 3-DOF arm's ``adapt`` (quasi-static samples after
the change) ``prior_rows=100`` lowers the peak ``h`` error from 2.5e5 to 66 (both runs still
fail their goals), while with 320 rich samples of a 1.5 kg payload it holds the model near the
old body (held-out nMSE 2.5 against 1e-7 without it), hence off by default.

Trust region: a solve is accepted only if ``M_phi(q)`` is positive definite and not near
singular (``lambda_min > 1e-6 lambda_max``) at the update's states; otherwise the ridge is
raised 10x at a time (the estimate moves toward the prior, which is positive definite) up to 8
times, and the last estimate is kept if none passes. ``update`` reports the raises as
``trust_raises`` (-1: kept).

What it assumes: a rigid serial chain with viscous joint friction and the URDF's kinematics
(joint axes and frames), which the project's own world and MuJoCo's simulate. Coulomb friction,
flexible joints or wrong kinematics are model errors it cannot absorb (a GP or MLP can).
"""
from __future__ import annotations

import torch

from .base import KnownActionJacobian, KnownInputVJP
from .kinematic import KinematicPredictor


def _f64(t: torch.Tensor) -> torch.Tensor:
    return t.to(torch.float64)


class _KnownJacobian(torch.autograd.Function):
    """``y = value(x, c)`` whose derivative ``J = dy/dx (N, m, k)`` is ``jacobian(x, c)``
    (analytically; ``c``: constants such as the estimate, saved and version-checked like any
    input autograd keeps): the gradient is ``g -> g J`` and the forward-mode tangent ``J t``,
    instead of a pass back through ``value``'s graph per output (what the input Jacobian costs at
    batch 1). Without a graph of the gradient (plain ``backward``) and with ``value_and_vjp``
    given (``(x, c) -> (y, vjp)``, ``vjp(g (N, m)) -> g J (N, k)``), the product is computed
    without forming ``J``, and ``vjp`` (the evaluation it closes over) is kept for the next
    backward on the same graph (``torch.autograd.functional.jacobian`` runs one per output);
    without ``value_and_vjp`` ``J`` is computed once and kept. With a graph of the gradient
    (``create_graph``, ``torch.func`` transforms) ``J`` is recomputed differentiably, so higher
    derivatives come from autograd through ``jacobian``. No gradient for ``c``. The vmap rule is
    generated (``torch.func.vmap`` over the VJP, as ``model_jacobian`` does)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(x, c, value, jacobian, value_and_vjp=None):
        return value(x, c).clone()          # a fresh tensor (forward AD refuses a view here)

    @staticmethod
    def setup_context(ctx, inputs, output):
        x, c, _, ctx.jacobian, ctx.value_and_vjp = inputs
        ctx.kept = None
        ctx.save_for_backward(x, c)
        ctx.save_for_forward(x, c)

    @staticmethod
    def backward(ctx, g):
        x, c = ctx.saved_tensors
        if torch.is_grad_enabled():
            J = ctx.jacobian(x, c)
        else:
            if ctx.value_and_vjp is not None:    # the product alone, no J
                if ctx.kept is None:
                    ctx.kept = ctx.value_and_vjp(x, c)[1]
                return ctx.kept(g), None, None, None, None
            if ctx.kept is None:
                ctx.kept = ctx.jacobian(x, c)
            J = ctx.kept
        return (g.unsqueeze(-2) @ J).squeeze(-2), None, None, None, None

    @staticmethod
    def jvp(ctx, t, *_):
        x, c = ctx.saved_tensors
        return (ctx.jacobian(x, c) * t.unsqueeze(-2)).sum(-1)


class InertialPredictor(KnownActionJacobian, KnownInputVJP, KinematicPredictor):
    """``h``: ``cat([a, q, qd]) (..., 3n) -> qdd (..., n)`` with learned inertial parameters.

    Args:
        arm: a :class:`torch_aif.robot.Arm`; only its kinematic tree, joint types, gravity and
            effort limits are used (a copy, with its inertias and damping zeroed).
        ridge: ridge toward the prior, relative to each parameter's diagonal of ``A`` (> 0).
        prior_mass, prior_radius: the prior body (kg, m; > 0).
        forgetting: per-sample forgetting factor ``lambda`` in (0, 1].
        forget_factor: the weight left to the old data by :meth:`forget_samples`, in [0, 1).
        prior_rows: strength of the prior at the old estimate after :meth:`forget_samples`, in
            old samples (>= 0; 0, the default: only the relative ``ridge``).
        armature: added to the diagonal of ``M_phi`` before the solve (>= 0, kg m^2).
        chunk: rows per regressor evaluation in :meth:`update` (memory bound).
    """

    kind = "inertial"
    FLOAT64_BUFFERS = ("weight", "phi0", "phi", "A", "b", "rows", "prior_precision")   # the estimate stays float64

    def __init__(self, arm, *, ridge: float = 1e-6, prior_mass: float = 1.0, prior_radius: float = 0.05,
                 forgetting: float = 1.0, forget_factor: float = 0.0, prior_rows: float = 0.0,
                 armature: float = 0.0, chunk: int = 256):
        n = self.joints_of(arm, "inertial_regressor")
        super().__init__(arm, 3 * n, n)
        checks = {"ridge": ridge > 0, "prior_mass": prior_mass > 0, "prior_radius": prior_radius > 0,
                  "forgetting": 0 < forgetting <= 1, "forget_factor": 0 <= forget_factor < 1,
                  "prior_rows": prior_rows >= 0,
                  "armature": armature >= 0, "chunk": int(chunk) >= 1}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"InertialPredictor: invalid {', '.join(bad)} (ridge, prior_mass, prior_radius > 0; "
                             "0 < forgetting <= 1; 0 <= forget_factor < 1; prior_rows >= 0; armature >= 0; chunk >= 1)")
        self.ridge, self.forgetting, self.forget_factor = float(ridge), float(forgetting), float(forget_factor)
        self.armature, self.chunk, self.prior_rows = float(armature), int(chunk), float(prior_rows)
        eff = _f64(arm.effort_limit.detach()).cpu()
        P = 11 * n
        prior = torch.zeros(n, 10, dtype=torch.float64)
        prior[:, 0] = prior_mass
        i0 = 0.4 * prior_mass * prior_radius ** 2
        prior[:, 4], prior[:, 7], prior[:, 9] = i0, i0, i0                      # Ixx, Iyy, Izz
        phi0 = torch.cat([prior.reshape(-1), torch.zeros(n, dtype=torch.float64)])
        self.register_buffer("weight", torch.where(torch.isfinite(eff) & (eff > 0), 1.0 / eff, torch.ones_like(eff)))
        self.register_buffer("phi0", phi0)
        self.register_buffer("phi", phi0.clone())
        self.register_buffer("A", torch.zeros(P, P, dtype=torch.float64))
        self.register_buffer("b", torch.zeros(P, dtype=torch.float64))
        self.register_buffer("rows", torch.zeros((), dtype=torch.float64))   # effective (forgotten) rows
        # precision of the prior at the old estimate after a change (forget_samples), per parameter
        self.register_buffer("prior_precision", torch.zeros(P, dtype=torch.float64))

    # ------------------------------------------------------------------ parameters
    @property
    def theta(self) -> torch.Tensor:
        """The current estimate of the inertial parameters ``(n, 10)`` (float64)."""
        return self.phi[:10 * self.n].reshape(self.n, 10)

    @property
    def beta(self) -> torch.Tensor:
        """The current estimate of the viscous damping ``(n,)`` (float64)."""
        return self.phi[10 * self.n:]

    # ------------------------------------------------------------------ forward
    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() and x.requires_grad:     # autograd may ask for dqdd/dx
            return _KnownJacobian.apply(x, self.phi, self._qdd, self._qdd_jacobian, self._qdd_value_and_vjp)
        return self._qdd(x, self.phi)

    def _qdd(self, x: torch.Tensor, phi: torch.Tensor, jacobian: bool | str = False):
        """``x (N, 3n) -> qdd (N, n)`` (and, with ``jacobian=True``, ``d qdd / dx (N, n, 3n)``;
        ``"tau"``: ``d qdd / da = (M_phi + armature 1)^-1 (N, n, n)``) by
        :meth:`torch_aif.robot.Arm.forward_dynamics_with` with the estimate ``phi``."""
        return self.kinematics.forward_dynamics_with(*self._dynamics_args(x, phi), armature=self.armature,
                                                     jacobian=jacobian)

    def _dynamics_args(self, x: torch.Tensor, phi: torch.Tensor):
        """``(theta (n, 10), damping (n,), q, qd, a)`` for ``Arm.forward_dynamics_with*`` from
        ``x = cat([a, q, qd]) (N, 3n)`` and the estimate ``phi`` (in ``x``'s dtype)."""
        n = self.n
        a, q, qd = x.split(n, -1)
        phi = phi.to(x.dtype)
        return phi[:10 * n].reshape(n, 10), phi[10 * n:], q, qd, a

    def _qdd_jacobian(self, x: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        return self._qdd(x, phi, jacobian=True)[1]

    def _qdd_value_and_vjp(self, x: torch.Tensor, phi: torch.Tensor):
        """``(qdd (N, n), vjp)`` for ``x (N, 3n)``: ``vjp(g (N, n)) -> g^T d qdd / dx (N, 3n)``
        (:meth:`torch_aif.robot.Arm.forward_dynamics_with_vjp`: ``lam = (M_phi + armature 1)^-T g``,
        ``(lam, -lam^T dID/dq, -(lam^T dID/dqd + beta lam))``, no ``(n, 3n)`` Jacobian)."""
        y, vjp = self.kinematics.forward_dynamics_with_vjp(*self._dynamics_args(x, phi), armature=self.armature)
        return y, lambda g: torch.cat(vjp(g), -1)

    def _value_and_input_vjp(self, x: torch.Tensor):
        """``(qdd (N, n), vjp)``, ``vjp(g (N, n)) -> g^T d qdd / dx (N, 3n)``, from one kinematic
        pass (:class:`~torch_aif.learners.base.KnownInputVJP`; what the agent's belief update
        asks for every step)."""
        return self._qdd_value_and_vjp(x, self.phi)

    def _value_and_action_jacobian(self, x: torch.Tensor):
        """``(qdd (N, n), dh/da = (M_phi(q) + armature 1)^-1 (N, n, n))`` for ``x (N, 3n)``: one
        kinematic pass and one LU solve, no derivative of the RNEA (:class:`KnownActionJacobian`)."""
        return self._qdd(x, self.phi, jacobian="tau")

    # ------------------------------------------------------------------ update
    def _regressor(self, q, qd, qdd) -> torch.Tensor:
        """Weighted ``[Y, diag(qd)]`` flattened: (N, n) x3 -> (N, n, 11 n), float64."""
        n = self.n
        Y = self.kinematics.inertial_regressor(q, qd, qdd).reshape(-1, n, 10 * n)
        Yb = torch.diag_embed(qd)
        return _f64(torch.cat([Y, Yb], -1)) * self.weight[:, None]

    def _update(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        n, N = self.n, x.shape[0]
        kdt = self.kinematics.dtype
        x, y = x.to(kdt), y.to(kdt)
        if self.forgetting < 1.0:
            decay = self.forgetting ** N
            self.A.mul_(decay)
            self.b.mul_(decay)
            self.rows.mul_(decay)
        sse = 0.0
        for s in range(0, N, self.chunk):
            xs, ys = x[s:s + self.chunk], y[s:s + self.chunk]
            Yw = self._regressor(xs[:, n:2 * n], xs[:, 2 * n:], ys).reshape(-1, 11 * n)
            aw = (_f64(xs[:, :n]) * self.weight).reshape(-1)
            sse += float(((Yw @ self.phi - aw) ** 2).sum())      # a-priori residual (before this solve)
            self.A.add_(Yw.T @ Yw)
            self.b.add_(Yw.T @ aw)
        self.rows.add_(N)
        raises = self._solve(x[:, n:2 * n])
        return dict(torque_rmse_prior=(sse / (N * n)) ** 0.5, rows=float(self.rows),
                    trust_raises=float(raises))

    TRUST_STEPS = 8        # ridge raises of the trust region (10x each)
    TRUST_ROWS = 64        # states of an update at which M_phi is checked

    @torch.no_grad()
    def _solve(self, q: torch.Tensor | None = None) -> int:
        """Solve the normal equations; with ``q (N, n)``, a trust region: the ridge is raised
        10x at a time (at most ``TRUST_STEPS`` times; the estimate moves toward the prior) until
        ``M_phi(q)`` is positive definite at every row, with ``lambda_min > 1e-6 lambda_max`` (a
        model that predicts ``qdd`` by inverting a singular or indefinite ``M`` is useless to the
        agent). Returns the number of raises (0: the plain solve), -1 if none was accepted (the
        estimate is kept)."""
        d = torch.diagonal(self.A)
        rho = self.ridge * (d + 1e-6 * d.mean()) + 1e-300   # per parameter: scale-free in its units
        for k in range(self.TRUST_STEPS + 1):
            r = rho * (10.0 ** k) + self.prior_precision
            phi = torch.linalg.solve(self.A + torch.diag(r), self.b + r * self.phi0)
            if bool(torch.isfinite(phi).all()) and (q is None or self._plausible(phi, q)):
                self.phi.copy_(phi)
                return k
        return -1

    def _plausible(self, phi: torch.Tensor, q: torch.Tensor) -> bool:
        """``M_phi(q)`` (at up to ``TRUST_ROWS`` of the rows) is positive definite and not near
        singular: ``lambda_min > 1e-6 lambda_max``."""
        n = self.n
        q = q[:: max(1, q.shape[0] // self.TRUST_ROWS)][: self.TRUST_ROWS].to(torch.float64)
        kin = self.kinematics
        theta = phi[:10 * n].reshape(n, 10).to(kin.dtype)
        M, _ = kin.dynamics_with(theta, q.to(kin.dtype), torch.zeros_like(q, dtype=kin.dtype))
        lam = torch.linalg.eigvalsh(M.double() + self.armature * torch.eye(n, dtype=torch.float64))
        return bool((lam[..., 0] > 1e-6 * lam[..., -1].abs()).all())

    def forget_samples(self) -> int:
        """The body changed: the current estimate becomes the prior mean ``phi_0`` and the data so
        far keep ``forget_factor`` of their weight (default 0: all forgotten). Directions the new
        samples excite are then learned from them alone, the others stay at the last estimate;
        mixing the two bodies' data instead gives a compromise that fits neither (on the 3-DOF
        arm with a 1.5 kg payload, held-out nMSE ~10-4e4 instead of 1e-6). Returns the number of
        (effective) rows forgotten."""
        rows = int(round(float(self.rows)))
        self.phi0.copy_(self.phi)
        if rows > 0 and self.prior_rows > 0:      # the old estimate, worth prior_rows samples of the old data
            per_row = torch.diagonal(self.A) / float(self.rows)
            torch.maximum(self.prior_precision, self.prior_rows * per_row, out=self.prior_precision)
        self.A.mul_(self.forget_factor)
        self.b.mul_(self.forget_factor)
        self.rows.mul_(self.forget_factor)
        return rows

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "prior_precision"            # checkpoints from before the change prior
        if key not in state_dict and prefix + "A" in state_dict:
            state_dict[key] = torch.zeros_like(self.prior_precision)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, parameters={11 * self.n}, ridge={self.ridge}, "
                f"forgetting={self.forgetting}, rows={float(self.rows):.0f}")


def inertial_h(arm, **options) -> InertialPredictor:
    """``h`` (3n -> n) by online inertial-parameter regression on ``arm``'s kinematic tree
    (:class:`InertialPredictor`; options are its keyword arguments)."""
    return InertialPredictor(arm, **options)
