"""A small smooth neural network trained continually from its own replay buffer.

Model: ``y = denorm_y( f_theta( norm_x(x) ) )`` with ``f_theta`` an MLP with smooth activations
(tanh default; SiLU and softplus offered). ReLU is not offered: its second derivative is zero
almost everywhere, and the free energy differentiates through the Jacobian of ``g_v``.

Normalisation: ``norm_x`` and ``norm_y`` are :class:`RunningNormalizer` s that observe the first
``warmup`` accepted samples and are then frozen. Why frozen: the network represents the target
*in normalised coordinates*; a normaliser that keeps moving changes the function the weights
encode under them, so the network (and Adam's moment estimates) would keep chasing a moving
coordinate system. After a few thousand samples of exploration the mean/std are known to a few
percent, which is all normalisation needs. Training starts with the first call that is owed a
step (the 16th sample under the default rule; the first call with ``steps_per_update``), with
the normaliser still moving, so the model is useful early.

Continual training (one call of ``update(x, y)`` with ``N`` new samples):
1. the new samples are pushed into the replay buffer (FIFO or reservoir, bounded);
2. ``S`` Adam steps are taken, each on a mini-batch of ``batch_size`` rows of which
   ``round(new_fraction * batch_size)`` are drawn from the ``N`` new samples and the rest from the
   replay buffer (uniformly, with replacement). ``S`` is ``steps_per_update`` when that is given
   (a fixed number per call, whatever ``N``); by default (``steps_per_update=None``) it follows
   the **replay-ratio rule**: every accepted sample buys ``replay_ratio`` mini-batch rows of
   training, i.e. ``replay_ratio / batch_size`` steps, the fraction carried over between calls
   (buffer ``step_credit``):

       S = floor(step_credit + N * replay_ratio / batch_size),   step_credit += N * replay_ratio / batch_size - S

   so after ``n`` samples the learner has taken exactly ``floor(n * replay_ratio / batch_size)``
   steps however the stream is chunked (a call can take none: its samples wait in the buffer).
   Compute thus follows the data: a stream of 10 samples per call and one of 160 get the same
   training per sample, where a fixed ``steps_per_update`` gives the first 16x more per sample;
3. the loss is the mean squared error in normalised output coordinates; the gradient (computed by
   a written-out backpropagation, equal to autograd's) is clipped to the global norm
   ``max_grad_norm`` before each step (0 = off), so one mini-batch with an outlier cannot throw
   the weights far;
4. if after the call any parameter or any tensor of Adam's state is non-finite, the call is undone:
   parameters, Adam's state and the step counter go back to what they were before it (the last
   finite state), ``n_rollbacks`` (a buffer) counts it and the returned dict says
   ``rollbacks: 1``. The new samples stay in the replay buffer (the base class already rejects
   non-finite rows, so a finite outlier is what can be left; clipping bounds its pull).

Served weights as a running average (opt-in, ``average > 0``; Polyak-Ruppert averaging): the
Adam steps move a *trained* copy of the weights ``theta_t``; predictions use the served weights

    theta_s <- average * theta_s + (1 - average) * theta_t      (once per ``update`` call)

so the served model follows the trained one with a lag of ``average / (1 - average)`` calls but
without the step-to-step scatter that noisy targets put into SGD's iterates (the trained copy
keeps Adam's trajectory: averaging changes what is predicted, not how training proceeds). For
learning while acting with noisy sensors the idea was that the newest noisy samples move the
trained model's value at a held goal every call while the served average moves far less; measured
on the noisy default arm (``results/noisy_online_g_v/``) it does not help: its lag slows the
learning that the reach needs (fewer goals reached). ``forget_samples`` (a declared change of
the body) restarts the average at the trained weights, so a payload is not averaged away.
``average = 0`` (default): one set of weights, exactly as without the option.

Rigid-body structure (opt-in, ``structure="rigid_body"``, for ``h``: ``x = (a, q, qd)`` with
``n`` joints each, ``y = qdd``): every rigid-body arm with viscous joint damping obeys

    qdd = M(q)^-1 (a - C(q, qd) qd - G(q) - beta qd)
        = A(q) a + sum_{j<=k} Gamma_jk(q) qd_j qd_k + D(q) qd + b(q),

affine in the torque, quadratic in the velocities, with coefficients that depend on ``q`` only
(and, for a revolute joint, on ``q`` only through ``sin q, cos q``). The network then maps
``phi(q) = [sin q_r, cos q_r, norm(q_p)]`` (``r`` revolute, ``p`` prismatic joints; option
``revolute``) to the coefficient matrix ``O(q) (n, K)`` and

    norm_y(y) = O(q) beta(x),   beta = [norm(a) (n), vech(norm(qd) norm(qd)^T) (n(n+1)/2), norm(qd) (n), 1],
    K = 2n + n(n+1)/2 + 1,

which holds in normalised units too (a normaliser is affine per coordinate). The network's input
is ``n``-dimensional (plus one per revolute joint) instead of ``3n``, the prediction is exactly
linear in the torque (so ``dh/da = A(q)`` is what the agent's action descends), and the
periodic encoding fits joint ranges wider than one turn. Measured (``python
bench/bench_mlp_stream.py --rows new,rigid_body``, 20k samples of an unseen arm's exploration in
chunks of 10, the class defaults otherwise): 3-DOF skew arm ``h`` nMSE 3.7e-2 plain, 1.8e-2
rigid_body, same throughput; UR5 0.77 / 0.64 (too little data for six joints over +-2 pi).

Readout adaptation (opt-in, :meth:`MLPPredictor.enable_readout_adaptation`, for learning
while acting, e.g. after a payload change): the hidden layers are frozen and each ``update``
refits only the last linear layer ``theta = [W | b] (d_out, H + 1)`` on the features
``phi = [f_hidden(norm_x(x)), 1] (H + 1)`` of the newest ``window`` samples, by ridge regression
towards the readout ``theta_0`` the network had when the mode was switched on:

    theta^T = (Phi^T Phi + rho I)^-1 (Phi^T T + rho theta_0^T),   T = norm_y(y) (window, d_out)

(windowed recursive least squares without forgetting-factor wind-up: directions the window does
not excite stay at ``theta_0``). A change of the body that is smooth in the features (a payload
changes ``M(q)`` and ``G(q)`` everywhere) is then tracked by a linear fit of a few hundred
samples instead of many SGD steps that also move the features.

The optimiser state is saved in ``state_dict`` (as extra state), so a restored predictor gives
the same predictions *and* continues training in the same way; the readout window is a set of
buffers, so it round-trips too.
"""
from __future__ import annotations

import copy
import math

import torch
from torch import nn

from .base import Predictor, RunningNormalizer
from .replay import ReplayBuffer

_ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU, "softplus": nn.Softplus}
STRUCTURES = ("plain", "rigid_body")

#: defaults of the replay-ratio rule (class docstring: how they were chosen, what they reach)
DEFAULT_LR = 1e-2
DEFAULT_REPLAY_RATIO = 16.0
DEFAULT_BATCH_SIZE = 256
DEFAULT_NEW_FRACTION = 0.0
DEFAULT_LR_DECAY_STEPS = 1000
DEFAULT_MAX_GRAD_NORM = 1.0


def check_average(average) -> None:
    """``average`` (served-weight averaging factor) must be a number in ``[0, 1)``."""
    if not (isinstance(average, (int, float)) and not isinstance(average, bool)
            and 0.0 <= float(average) < 1.0):
        raise ValueError(f"MLPPredictor: average must be a number in [0, 1) (0 = off), got {average!r}")


class MLPPredictor(Predictor):
    """Multi-layer perceptron predictor ``(..., in_features) -> (..., out_features)``.

    Args:
        in_features, out_features: sizes of ``x`` and ``y``.
        hidden: widths of the hidden layers (default ``(64, 64)``).
        activation: ``"tanh"`` (default), ``"silu"`` or ``"softplus"``.
        lr: Adam learning rate (default 1e-2; it was 3e-3 with one small step per call).
        lr_min: the learning rate decays as ``lr / sqrt(1 + steps / lr_decay_steps)`` but never
            below ``lr_min`` (Robbins-Monro-like decay; ``lr_decay_steps=0`` disables it).
        lr_decay_steps: see ``lr_min`` (default 1000 steps; 5000 before the replay-ratio rule).
        steps_per_update: Adam steps per ``update`` call, a fixed number whatever the call's
            size; ``None`` (default) = the replay-ratio rule (module doc).
        replay_ratio: mini-batch rows trained per accepted sample under the rule (default 16:
            one step of 256 rows per 16 samples); ignored when ``steps_per_update`` is given.
        batch_size: rows per Adam step (default 256).
        new_fraction: share of each mini-batch drawn from the newest samples (default 0: pure
            replay; 1 = newest only). With 10 samples per call and 256 rows a step, any mix
            repeats each new sample many times in one step, which only added noise (issue 13).
        buffer_capacity: replay buffer size (default 20000).
        buffer_policy: ``"fifo"`` (default) or ``"reservoir"``.
        warmup: number of accepted samples after which the normalisers freeze (default 2000).
        weight_decay: Adam weight decay (default 0).
        max_grad_norm: global gradient-norm clip of each step, in normalised units (default 1.0;
            on the bench stream below the norms are ~0.3 (median) and < 0.61 after the first 500
            samples, so it only acts on the first steps and on outliers; 0 = off).
        seed: seeds the weight init and the buffer's sampler.
        average: in ``[0, 1)``: the served weights are a running average of the trained ones with
            this factor per ``update`` call (module doc; default 0 = off).
        structure: ``"plain"`` (default: ``y = f(x)``) or ``"rigid_body"`` (module doc; needs
            ``in_features = 3 * out_features``).
        revolute: for ``"rigid_body"``, one bool per joint (default all revolute): which joint
            angles are encoded as ``sin, cos``. The experiments pass the URDF's joint types.

    Defaults (issue 13, ``python bench/bench_mlp_stream.py``: an arm they were not tuned on, the
    3-DOF skew arm of ``tests/assets``, its ``learn`` exploration stream of 8 arms, 20k ``h``
    samples fed in chunks of 10, float32, 1 thread, held-out nMSE on another seed's trajectory;
    a 2-core machine shared with 3-5 other jobs, so throughputs are lower bounds): the old
    defaults (one step of 64 rows per call, lr 3e-3, 2000 steps) end at h nMSE 6.7e-2 at
    4.0-4.4k samples/s; these (1250 steps of 256 rows, lr 1e-2) at 3.9e-2 at 5.1-7.8k samples/s
    (wall / CPU time); one 64-row step per *sample* (20k steps) reaches only 2.0e-2, at 1.5k
    samples/s; ``replay_ratio=32``: 3.1e-2 at ~4.5k samples/s. On the planar 2-link arm: old
    5.1e-2, these 2.8e-2. Issue 13's targets (<= 1e-2 at >= 10k samples/s) are *not* met on these
    streams and this machine (not even the accuracy alone at 20x the compute).

    For the robot stream of ``bench/bench_learning.py`` (64 samples per call) its own
    ``RECOMMENDED`` options (``steps_per_update=32, batch_size=128, lr=3e-3,
    lr_decay_steps=2000, warmup=1000``: held-out nMSE after 20k samples h 5.6e-4, g_v 8.3e-6)
    remain the measured reference.
    """

    kind = "mlp"

    def __init__(self, in_features: int, out_features: int, *, hidden=(64, 64),
                 activation: str = "tanh", lr: float = DEFAULT_LR, lr_min: float = 1e-4,
                 lr_decay_steps: int = DEFAULT_LR_DECAY_STEPS, steps_per_update: int | None = None,
                 replay_ratio: float = DEFAULT_REPLAY_RATIO, batch_size: int = DEFAULT_BATCH_SIZE,
                 new_fraction: float = DEFAULT_NEW_FRACTION, buffer_capacity: int = 20000,
                 buffer_policy: str = "fifo", warmup: int = 2000, weight_decay: float = 0.0,
                 max_grad_norm: float = DEFAULT_MAX_GRAD_NORM, seed: int = 0,
                 structure: str = "plain", revolute=None, average: float = 0.0):
        super().__init__(in_features, out_features)
        if structure not in STRUCTURES:
            raise ValueError(f"MLPPredictor: unknown structure {structure!r}; valid: {', '.join(STRUCTURES)}")
        n = out_features
        if structure == "rigid_body":
            if in_features != 3 * n:
                raise ValueError(f"MLPPredictor: structure='rigid_body' is for h, (a, q, qd) (3n) -> qdd (n); "
                                 f"got in_features={in_features}, out_features={out_features}")
            revolute = [True] * n if revolute is None else [bool(r) for r in revolute]
            if len(revolute) != n:
                raise ValueError(f"MLPPredictor: revolute must have one entry per joint ({n}), got {len(revolute)}")
        elif revolute is not None:
            raise ValueError("MLPPredictor: revolute is an option of structure='rigid_body'")
        self.structure = structure
        if activation not in _ACTIVATIONS:
            raise ValueError(f"MLPPredictor: unknown activation {activation!r}; valid: "
                             f"{', '.join(_ACTIVATIONS)} (ReLU is excluded: no useful 2nd derivative)")
        hidden = tuple(int(h) for h in hidden)
        if len(hidden) == 0 or min(hidden) < 1:
            raise ValueError(f"MLPPredictor: hidden must be a non-empty list of widths >= 1, got {hidden}")
        for name, val in (("lr", lr), ("lr_min", lr_min)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"MLPPredictor: {name} must be a positive number, got {val!r}")
        for name, val in (("steps_per_update", steps_per_update), ("batch_size", batch_size)):
            if name == "steps_per_update" and val is None:
                continue
            if not isinstance(val, int) or isinstance(val, bool) or val < 1:
                raise ValueError(f"MLPPredictor: {name} must be an int >= 1, got {val!r}")
        if not (isinstance(replay_ratio, (int, float)) and not isinstance(replay_ratio, bool)
                and math.isfinite(replay_ratio) and replay_ratio > 0):
            raise ValueError(f"MLPPredictor: replay_ratio must be a finite number > 0, got {replay_ratio!r}")
        if not (isinstance(max_grad_norm, (int, float)) and not isinstance(max_grad_norm, bool)
                and math.isfinite(max_grad_norm) and max_grad_norm >= 0):
            raise ValueError(f"MLPPredictor: max_grad_norm must be a finite number >= 0 (0 = off), "
                             f"got {max_grad_norm!r}")
        for name, val in (("lr_decay_steps", lr_decay_steps), ("warmup", warmup)):
            if not isinstance(val, int) or isinstance(val, bool) or val < 0:
                raise ValueError(f"MLPPredictor: {name} must be an int >= 0, got {val!r}")
        if not (0.0 <= float(new_fraction) <= 1.0):
            raise ValueError(f"MLPPredictor: new_fraction must be in [0, 1], got {new_fraction!r}")
        check_average(average)
        self.hidden = hidden
        self.activation = activation
        self.lr, self.lr_min, self.lr_decay_steps = float(lr), float(lr_min), lr_decay_steps
        self.steps_per_update = steps_per_update
        self.replay_ratio = float(replay_ratio)
        self.max_grad_norm = float(max_grad_norm)
        self.batch_size = batch_size
        self.new_fraction = float(new_fraction)
        self.warmup = warmup
        self.weight_decay = float(weight_decay)
        self.average = float(average)
        self._trained = None    # the trained weights when average > 0 (module doc), else None

        gen = torch.Generator().manual_seed(int(seed))
        d_net_in, d_net_out = in_features, out_features
        if structure == "rigid_body":
            rev = torch.tensor(revolute, dtype=torch.bool)
            self.register_buffer("rb_revolute", rev)
            # integer indices, not boolean masks: a traced graph (FastAgent) needs static shapes
            self.register_buffer("rb_rev_idx", torch.nonzero(rev)[:, 0], persistent=False)
            self.register_buffer("rb_pri_idx", torch.nonzero(~rev)[:, 0], persistent=False)
            self.register_buffer("rb_iu", torch.triu_indices(n, n), persistent=False)
            self._rb_k = 2 * n + n * (n + 1) // 2 + 1
            d_net_in, d_net_out = n + int(rev.sum()), n * self._rb_k
        layers, d = [], d_net_in
        for h in hidden:
            layers += [nn.Linear(d, h), _ACTIVATIONS[activation]()]
            d = h
        layers.append(nn.Linear(d, d_net_out))
        self.net = nn.Sequential(*layers)
        self._lins = [m for m in self.net if isinstance(m, nn.Linear)]  # same objects after .to()
        with torch.no_grad():  # seeded init (same scheme as nn.Linear's default, but reproducible)
            for m in self.net:
                if isinstance(m, nn.Linear):
                    bound = 1.0 / math.sqrt(m.in_features)
                    m.weight.copy_(torch.rand(m.weight.shape, generator=gen) * 2 * bound - bound)
                    m.bias.copy_(torch.rand(m.bias.shape, generator=gen) * 2 * bound - bound)
        self.norm_x = RunningNormalizer(in_features)
        self.norm_y = RunningNormalizer(out_features)
        self.buffer = ReplayBuffer(buffer_capacity, in_features, out_features,
                                   policy=buffer_policy, seed=int(seed) + 1)
        self.register_buffer("n_steps", torch.zeros((), dtype=torch.long))
        # replay-ratio rule: fractional Adam steps owed (carried between calls, so the count is
        # exactly floor(replay_ratio * n_seen / batch_size) over the stream); float64 for exactness
        self.register_buffer("step_credit", torch.zeros((), dtype=torch.float64))
        # updates whose result was non-finite and were undone (parameters + Adam state restored)
        self.register_buffer("n_rollbacks", torch.zeros((), dtype=torch.long))
        self._snap = None       # preallocated copies of the parameters and Adam state (rollback)
        # the last step's loss, for calls that take no step; in a dict, not a float attribute:
        # FastAgent keys its traced graphs on a module's plain int/float/bool/str attributes
        self._last = {"loss": float("nan")}
        self._opt = None  # created lazily so it follows .to() of the parameters
        self._opt_key = None
        self._register_readout(0)

    # ------------------------------------------------------------------ readout adaptation
    def _register_readout(self, window: int) -> None:
        """(Re)allocate the readout window buffers for ``window`` samples (0 = mode off)."""
        w = self.net[-1].weight
        f = w.shape[1] + 1
        self.register_buffer("ro_phi", torch.zeros(window, f, dtype=w.dtype, device=w.device))
        self.register_buffer("ro_t", torch.zeros(window, self.out_features, dtype=w.dtype,
                                                 device=w.device))
        self.register_buffer("ro_theta0", torch.zeros(self.out_features, f, dtype=w.dtype,
                                                      device=w.device))
        self.register_buffer("ro_count", torch.zeros((), dtype=torch.long, device=w.device))
        self.register_buffer("ro_ridge", torch.tensor(1.0,
                                                      dtype=torch.float64, device=w.device))

    _READOUT_BUFFERS = ("ro_phi", "ro_t", "ro_theta0", "ro_count", "ro_ridge")

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # the readout window's size comes with the checkpoint (so a checkpoint written in readout
        # mode restores the mode); a checkpoint from before the mode existed loads with it off
        # buffers added after the first checkpoints were written (issue 13/14): absent = fresh
        state_dict.setdefault(prefix + "step_credit", torch.zeros((), dtype=torch.float64))
        state_dict.setdefault(prefix + "n_rollbacks", torch.zeros((), dtype=torch.long))
        ro = {n: state_dict.get(prefix + n) for n in self._READOUT_BUFFERS}
        if ro["ro_phi"] is None:
            for n in self._READOUT_BUFFERS:
                state_dict[prefix + n] = getattr(self, n)
        elif ro["ro_phi"].shape[0] != self.readout_window:
            self._register_readout(int(ro["ro_phi"].shape[0]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def readout_window(self) -> int:
        """Samples in the readout-adaptation window (0: the mode is off)."""
        return self.ro_phi.shape[0]

    def enable_readout_adaptation(self, window: int, ridge: float = 1.0) -> None:
        """Switch ``update`` to readout adaptation (module doc) over the newest ``window`` samples.

        ``ridge`` is ``rho`` (normalised units; the features are tanh/SiLU activations of order 1,
        so ``rho = 1`` weighs ``theta_0`` like one sample). ``window = 0`` switches back to SGD.
        The window and ``rho`` are buffers: ``load_state_dict`` of a checkpoint written in this
        mode restores the mode.
        """
        if isinstance(window, bool) or not isinstance(window, int) or window < 0:
            raise ValueError(f"MLPPredictor: readout window must be an int >= 0, got {window!r}")
        if window > 0 and self.structure != "plain":
            raise ValueError(f"MLPPredictor: readout adaptation needs structure='plain' (this h has "
                             f"structure={self.structure!r})")
        if not (isinstance(ridge, (int, float)) and math.isfinite(ridge) and ridge > 0):
            raise ValueError(f"MLPPredictor: readout ridge must be a positive number, got {ridge!r}")
        self._register_readout(int(window))
        self.ro_ridge.fill_(float(ridge))

    def _features(self, xn: torch.Tensor) -> torch.Tensor:
        """``[f_hidden(xn), 1] (N, H + 1)``: the last hidden layer's activations and a bias column."""
        z = self.net[:-1](xn)
        return torch.cat([z, torch.ones_like(z[:, :1])], -1)

    def _update_readout(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        """Push ``(phi, norm_y(y))`` into the window and refit the readout (module doc)."""
        W, cap = self.ro_phi, self.readout_window
        lin = self.net[-1]
        with torch.no_grad():
            if int(self.ro_count) == 0:
                self.ro_theta0.copy_(torch.cat([lin.weight, lin.bias[:, None]], 1))
            phi = self._features(self.norm_x.normalize(x)).to(W.dtype)
            t = self.norm_y.normalize(y).to(W.dtype)
            n0 = int(self.ro_count)
            for i in range(phi.shape[0]):              # ring buffer (a few samples per call)
                j = (n0 + i) % cap
                self.ro_phi[j] = phi[i]
                self.ro_t[j] = t[i]
            self.ro_count += phi.shape[0]
            n = min(int(self.ro_count), cap)
            P, T = self.ro_phi[:n].double(), self.ro_t[:n].double()
            rho = float(self.ro_ridge)
            A = P.T @ P + rho * torch.eye(P.shape[1], dtype=torch.float64, device=P.device)
            B = P.T @ T + rho * self.ro_theta0.double().T
            theta = torch.linalg.solve(A, B).T                         # (d_out, H + 1)
            lin.weight.copy_(theta[:, :-1].to(lin.weight.dtype))
            lin.bias.copy_(theta[:, -1].to(lin.bias.dtype))
            resid = float(((P @ theta.T - T) ** 2).mean())
        return {"loss": resid, "loss_mean": resid, "lr": 0.0, "steps": 0.0, "rollbacks": 0.0,
                "buffer": float(len(self.buffer)), "readout_window": float(n)}

    # ------------------------------------------------------------------ forward
    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (N, d_in) -> y (N, d_out)``; smooth, so differentiable to any order."""
        xn = self.norm_x.normalize(x)
        if self.structure == "plain":
            return self.norm_y.denormalize(self.net(xn))
        phi, beta = self._rb_inputs(xn)
        return self.norm_y.denormalize(self._rb_contract(self.net(phi), beta))

    def _rb_inputs(self, xn: torch.Tensor):
        """Rigid-body structure (module doc): ``xn (N, 3n)`` normalised ``(a, q, qd)`` ->
        ``phi (N, n + n_revolute)``, the network's input, and ``beta (N, K)``, the basis."""
        n = self.out_features
        an, qn, qdn = xn[:, :n], xn[:, n:2 * n], xn[:, 2 * n:]
        q = qn * self.norm_x.std[n:2 * n] + self.norm_x.mean[n:2 * n]      # raw angles for sin/cos
        qr = q.index_select(1, self.rb_rev_idx)
        phi = torch.cat([torch.sin(qr), torch.cos(qr), qn.index_select(1, self.rb_pri_idx)], -1)
        qq = (qdn[:, :, None] * qdn[:, None, :])[:, self.rb_iu[0], self.rb_iu[1]]
        beta = torch.cat([an, qq, qdn, torch.ones_like(an[:, :1])], -1)
        return phi, beta

    def _rb_contract(self, o: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        """``o (N, n K)`` coefficients, ``beta (N, K)`` -> ``norm_y(y) = O beta (N, n)``."""
        return (o.unflatten(-1, (self.out_features, self._rb_k)) * beta[:, None, :]).sum(-1)

    # ------------------------------------------------------------------ training
    def _optimizer(self) -> torch.optim.Optimizer:
        w = self.net[0].weight
        # (Re)build after construction, load_state_dict or a .to() that changed dtype/device.
        if self._opt is None or self._opt_key != (w.dtype, w.device):
            self._opt_key = (w.dtype, w.device)
            if self._opt is not None:  # keep Adam's moments across a dtype/device move
                self._pending_opt_state = self._opt.state_dict()
            try:  # the fused kernel: ~25 % less time per step at these sizes (same algorithm)
                self._opt = torch.optim.Adam(self.net.parameters(), lr=self.lr,
                                             weight_decay=self.weight_decay, fused=True)
                fused = True
            except (RuntimeError, TypeError, ValueError):  # older torch / unsupported device
                self._opt = torch.optim.Adam(self.net.parameters(), lr=self.lr,
                                             weight_decay=self.weight_decay)
                fused = False
            if getattr(self, "_pending_opt_state", None) is not None:
                self._opt.load_state_dict(self._pending_opt_state)
                self._pending_opt_state = None
                for g in self._opt.param_groups:  # a saved group carries the saver's choice
                    g["fused"], g["foreach"] = (True, None) if fused else (None, g.get("foreach"))
            self._snap = None
            self._params = list(self.net.parameters())
        return self._opt

    def current_lr(self) -> float:
        return self._lr_at(int(self.n_steps))

    def _lr_at(self, n_steps: int) -> float:
        """The learning rate after ``n_steps`` Adam steps (class doc: ``lr``, ``lr_min``)."""
        if self.lr_decay_steps == 0:
            return self.lr
        return max(self.lr_min, self.lr / math.sqrt(1.0 + n_steps / self.lr_decay_steps))

    def steps_for(self, n_new: int) -> int:
        """Adam steps the next ``update`` with ``n_new`` accepted samples takes (no side effect).

        Explicit ``steps_per_update``: that many. Otherwise the replay-ratio rule
        ``floor(step_credit + n_new * replay_ratio / batch_size)`` (class docstring).
        """
        if self.steps_per_update is not None:
            return int(self.steps_per_update)
        return int(math.floor(float(self.step_credit) + n_new * self.replay_ratio / self.batch_size))

    def _state_tensors(self, opt) -> list:
        """Parameters, then every tensor of Adam's state (what a rollback restores)."""
        ts = list(self._params)
        for p in self._params:
            st = opt.state.get(p)
            if st:
                ts += [st[k] for k in sorted(st) if torch.is_tensor(st[k])]
        return ts

    @torch.no_grad()
    def _save_snapshot(self, opt) -> list:
        """Copy the parameters and Adam's state into preallocated tensors; return the originals.

        (Re)allocated when the state's layout changes (Adam's first step adds its moments; a
        dtype/device move rebuilds the optimiser, which drops ``_snap``)."""
        ts = self._state_tensors(opt)
        if self._snap is None or len(self._snap) != len(ts):
            self._snap = [t.clone() for t in ts]
        else:
            torch._foreach_copy_(self._snap, ts)
        return ts

    @torch.no_grad()
    def _loss_and_grads(self, xb: torch.Tensor, yb: torch.Tensor) -> torch.Tensor:
        """MSE of ``net(xb)`` against ``yb`` (both normalised, ``(B, d)``); writes each parameter's
        ``.grad``. Backpropagation written out for the ``Linear -> act -> ... -> Linear`` stack
        (a handful of matrix products instead of autograd's graph: ~2-3x less time per step at
        these sizes; ``tests/learners/test_mlp.py`` checks it against autograd)."""
        lins = self._lins
        act = self.activation
        inputs, saved = [], []
        beta = None
        if self.structure == "plain":
            h = xb
        else:
            h, beta = self._rb_inputs(xb)
        for j, lin in enumerate(lins):
            inputs.append(h)
            z = torch.addmm(lin.bias, h, lin.weight.t())
            if j == len(lins) - 1:
                h = z
            elif act == "tanh":
                h = torch.tanh(z)
                saved.append(h)
            elif act == "silu":
                sg = torch.sigmoid(z)
                h = z * sg
                saved.append(sg * (1 + z * (1 - sg)))
            else:  # softplus (beta 1): derivative sigmoid(z)
                h = nn.functional.softplus(z)
                saved.append(torch.sigmoid(z))
        r = (h if beta is None else self._rb_contract(h, beta)) - yb
        loss = (r * r).mean()
        g = r * (2.0 / r.numel())
        if beta is not None:      # d(O beta)/dO: the outer product of the output gradient and beta
            g = (g[:, :, None] * beta[:, None, :]).flatten(1)
        for j in range(len(lins) - 1, -1, -1):
            lin = lins[j]
            lin.weight.grad = g.t() @ inputs[j]
            lin.bias.grad = g.sum(0)
            if j > 0:
                g = g @ lin.weight
                d = saved[j - 1]
                g = g - g * d * d if act == "tanh" else g * d
        return loss

    def _update(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        """Push ``x (N, d_in)``, ``y (N, d_out)`` into the buffer and take the Adam steps."""
        x = x.to(self.norm_x.mean)
        y = y.to(self.norm_y.mean)
        if int(self.n_seen) < self.warmup:
            k = min(x.shape[0], self.warmup - int(self.n_seen))
            self.norm_x.observe(x[:k])
            self.norm_y.observe(y[:k])
            if int(self.n_seen) + k >= self.warmup:
                self.norm_x.freeze()
                self.norm_y.freeze()
        self.buffer.add(x, y)
        if self.readout_window > 0 and bool(self.norm_x.frozen):
            return self._update_readout(x, y)
        opt = self._optimizer()
        steps = self.steps_for(x.shape[0])
        if self.steps_per_update is None:
            self.step_credit.add_(x.shape[0] * self.replay_ratio / self.batch_size - steps)
        out = {"lr": self.current_lr(), "steps": float(steps), "buffer": float(len(self.buffer)),
               "rollbacks": 0.0, "grad_norm": float("nan")}
        if steps == 0:
            return {"loss": self._last["loss"], "loss_mean": self._last["loss"], **out}
        n_new = int(round(self.new_fraction * self.batch_size))
        n_old = self.batch_size - n_new
        gen = self.buffer._gen  # one seeded stream for all sampling of this learner
        # the normalisers do not move within one call: normalise all rows of all steps at once
        mx, sx, my, sy = self.norm_x.mean, self.norm_x.std, self.norm_y.mean, self.norm_y.std
        dx, dy = x.shape[1], y.shape[1]
        if n_new == 0:                       # pure replay (the default): no mixing to do
            xb, yb = self.buffer.sample(steps * n_old)
        else:
            idx = torch.randint(0, x.shape[0], (steps * n_new,), generator=gen).to(x.device)
            xo, yo = self.buffer.sample(steps * n_old)
            xb = torch.cat([x[idx].reshape(steps, n_new, dx), xo.reshape(steps, n_old, dx)], 1)
            yb = torch.cat([y[idx].reshape(steps, n_new, dy), yo.reshape(steps, n_old, dy)], 1)
        xb = ((xb - mx) / sx).reshape(steps, self.batch_size, dx)
        yb = ((yb - my) / sy).reshape(steps, self.batch_size, dy)
        params = self._params
        served = self._to_trained(params)      # None unless averaging: then params hold theta_t
        tensors = self._save_snapshot(opt)
        n_steps0 = int(self.n_steps)
        losses, gnorm = [], None
        with torch.no_grad():
            for i in range(steps):
                for g in opt.param_groups:
                    g["lr"] = self._lr_at(n_steps0 + i)
                loss = self._loss_and_grads(xb[i], yb[i])
                if self.max_grad_norm > 0:
                    # global-norm clipping (what clip_grad_norm_ does, in 4 ops): g *= min(1, c / |g|);
                    # a non-finite norm leaves non-finite gradients, caught by the check below
                    grads = [p.grad for p in params]
                    gnorm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
                    torch._foreach_mul_(grads, (self.max_grad_norm / (gnorm + 1e-6)).clamp(max=1.0))
                opt.step()
                losses.append(loss)
        self.n_steps += steps
        losses = torch.stack(losses)
        # one finiteness check of everything the steps wrote (a norm is non-finite iff some
        # element is, short of an overflow to inf, which is itself a failure)
        if not bool(torch.isfinite(torch.stack(torch._foreach_norm(self._state_tensors(opt)))).all()):
            with torch.no_grad():
                now = self._state_tensors(opt)
                if len(now) == len(tensors):
                    torch._foreach_copy_(tensors, self._snap)
                else:  # Adam had no state before this call: back to none
                    torch._foreach_copy_(now[:len(params)], self._snap[:len(params)])
                    opt.state.clear()
            if served is not None:             # back to the served weights of before the call
                with torch.no_grad():
                    torch._foreach_copy_(params, served)
            self.n_steps.fill_(n_steps0)
            self.n_rollbacks += 1
            out.update(rollbacks=1.0, steps=0.0)
            return {"loss": float("nan"), "loss_mean": float("nan"), **out}
        if served is not None:
            self._to_served(params, served)
        self._last["loss"] = float(losses[-1])
        out.update(lr=self.current_lr(), grad_norm=float(gnorm) if gnorm is not None else float("nan"))
        return {"loss": self._last["loss"], "loss_mean": float(losses.mean()), **out}

    @torch.no_grad()
    def _to_trained(self, params):
        """Averaging on: put the trained weights into ``params`` (which the Adam steps move) and
        return a copy of the served ones; off: ``None``, nothing changes. The first averaged call
        starts the trained copy at the served weights."""
        if self.average <= 0.0:
            return None
        served = [p.detach().clone() for p in params]
        if self._trained is None or len(self._trained) != len(params):
            self._trained = [t.clone() for t in served]
        elif self._trained[0].dtype != params[0].dtype or self._trained[0].device != params[0].device:
            self._trained = [t.to(p) for t, p in zip(self._trained, params)]
        torch._foreach_copy_(params, self._trained)
        return served

    @torch.no_grad()
    def _to_served(self, params, served) -> None:
        """After the steps: keep ``params`` as the new trained weights and serve
        ``average * served + (1 - average) * trained`` (module doc)."""
        torch._foreach_copy_(self._trained, params)
        torch._foreach_copy_(params, served)
        torch._foreach_lerp_(params, self._trained, 1.0 - self.average)

    def forget_samples(self) -> int:
        """Clear the replay buffer (after a change of the body; see ``learners.change``); with
        averaging on, the served weights restart at the trained ones."""
        n = len(self.buffer)
        self.buffer.clear()
        if self._trained is not None:
            with torch.no_grad():
                torch._foreach_copy_(list(self.net.parameters()), self._trained)
        return n

    # ------------------------------------------------------------------ state
    def get_extra_state(self):
        opt = self._opt.state_dict() if self._opt is not None else getattr(self, "_pending_opt_state", None)
        # deep copy: Adam updates its moment tensors in place, a saved state must not change
        trained = None if self._trained is None else [t.detach().clone() for t in self._trained]
        return {"optimizer": copy.deepcopy(opt), "trained": trained}

    def set_extra_state(self, state) -> None:
        self._opt = None
        self._pending_opt_state = state.get("optimizer")
        trained = state.get("trained")
        self._trained = None if trained is None else [t.clone() for t in trained]

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, hidden={self.hidden}, activation={self.activation!r}, "
                f"lr={self.lr}, steps_per_update={self.steps_per_update}, replay_ratio={self.replay_ratio}, "
                f"batch_size={self.batch_size}, max_grad_norm={self.max_grad_norm}, "
                f"new_fraction={self.new_fraction}, warmup={self.warmup}, structure={self.structure!r}, "
                f"average={self.average}")
