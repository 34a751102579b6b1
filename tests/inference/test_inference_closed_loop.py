"""Closed-loop perception (paper Fig. 4) and reaching (paper Fig. 6) with the analytic models.

The real default arm (``torch_aif.robot.DEFAULT_URDF``), its camera, the simulator and the ground
truth ``g_v``/``h`` of ``torch_aif.learners``. One control step with these analytic models costs
tens of milliseconds of Python overhead (RNEA/CRBA and the camera are many small ops), so the
full protocol (20 random joint goals + 10 image goals, noise-free and noisy, the static-prior form
beside the default) takes about a minute per scenario; it runs by default (CI included) and
``pytest -m "not slow"`` skips it during development. Every scenario prints its numbers
(``pytest -s``).
"""

import pytest
import torch

import torch_aif.learners as learners  # noqa: E402
import torch_aif.robot as robot  # noqa: E402
import torch_aif.sim as sim_mod  # noqa: E402

from torch_aif.inference import ActiveInferenceAgent, AgentConfig  # noqa: E402
from torch_aif.inference.fast import SCALAR_LOOP_OPTIONS, FastAgent  # noqa: E402

slow = pytest.mark.slow
DT = torch.float64


def fast_agent(**kw):
    """The compiled agent without Inductor's SIMD vectorisation (``SCALAR_LOOP_OPTIONS``).

    The same graph and the same operations, compiled to scalar C++ loops: the analytic models'
    float64 graph (RNEA, CRBA, the camera and their derivatives) compiled in 83-89 s instead of
    188-206 s cold (one 20-arm joint-goal agent, 2 cores shared with other jobs, measured), and
    stepped no slower (0.9-1.1 ms against 1.6 ms). This module compiles five such graphs."""
    return FastAgent(**kw, options=SCALAR_LOOP_OPTIONS)


@pytest.fixture(scope="module")
def world():
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    cam = robot.default_camera(arm)
    return arm, cam, learners.analytic_g_v(arm, cam), learners.analytic_h(arm)


@slow
def test_perception_fig4(world):
    """Belief 0.5 rad off, arm driven by the Matsuoka oscillator, no action: after 1 s the RMSE
    of mu - q < 0.01 rad and of mu1 - qd < 0.05 rad/s (window [1.0, 1.1] s)."""
    arm, cam, g_v, h = world
    sim = sim_mod.Simulator(arm, cam, batch_shape=(1,), integrator="semi_implicit_euler")
    # bias ~ the shoulder's gravity torque so the oscillation stays inside the joint limits
    osc = sim_mod.MatsuokaOscillator(2, batch_shape=(1,), gain=1.5, bias=[-4.0, 0.0], seed=0)
    obs = sim.reset()
    agent = ActiveInferenceAgent(g_v=g_v, h=h, config=AgentConfig(act=False))
    agent.reset(obs.q + 0.5)
    T, t_eval = 1100, 1000
    err = []
    for k in range(T):
        obs = sim.step(osc.step())
        agent.step(obs, applied_action=obs.tau)        # efference copy of the applied torque
        if k + 1 >= t_eval:
            b = agent.belief
            err.append(torch.stack([b.mu - obs.q_true, b.mu1 - obs.qd_true, b.mu2 - obs.qdd_true,
                                    obs.qdd_true]))
    e = torch.stack(err)                                # (t, 4, 1, n)
    rmse = e[:, :3].pow(2).mean(dim=(0, 2, 3)).sqrt()
    spread = e[:, 3].std()
    print(f"\nperception after 1 s: rmse mu-q {rmse[0]:.2e} rad, mu1-qd {rmse[1]:.2e} rad/s, "
          f"mu2-qdd {rmse[2]:.2e} rad/s^2 ({100 * rmse[2] / spread:.1f}% of the qdd spread)")
    assert torch.isfinite(e).all() and not agent.diverged.any()
    assert rmse[0] < 0.01
    assert rmse[1] < 0.05


def reach(world, q_goals, v_goals, noise=None, form="attractor", T=5000, stop_when_settled=False,
          hold=300, agent_cls=ActiveInferenceAgent):
    """Run one batched simulation: joint goals (J, n) then image goals (I, 2). Returns numbers.

    ``agent_cls=fast_agent`` steps the compiled agent (the eager agent's numbers,
    tests/inference/test_fast.py; 2 ms instead of 37 ms a step at batch 20 with the analytic
    models, measured): the long batched protocols use it, the paper-goal run the eager agent."""
    arm, cam, g_v, h = world
    J, I = q_goals.shape[0], v_goals.shape[0]
    B = J + I
    sim = sim_mod.Simulator(arm, cam, batch_shape=(B,), integrator="semi_implicit_euler",
                            noise=noise or sim_mod.SensorNoise(), true_acceleration=False, seed=1)
    obs = sim.reset()
    make = AgentConfig.for_noise if noise is not None else AgentConfig
    cfg = make(torque_limit=arm.effort_limit.tolist(), goal_form=form).check()
    parts = []
    for sl, kw in ((slice(0, J), dict(q_star=q_goals)), (slice(J, B), dict(v_star=v_goals))):
        if sl.stop > sl.start:
            agent = agent_cls(g_v=g_v, h=h, config=cfg)
            agent.reset(obs.q[sl].clone())
            agent.set_goal(**kw)
            parts.append((agent, sl))
    tau = obs.q.new_zeros(B, 2)
    q_min, q_max = obs.q_true.clone(), obs.q_true.clone()
    settle = torch.full((B,), float("nan"), dtype=DT)
    tol = torch.cat([q_goals.new_full((J,), 0.01), q_goals.new_full((I,), 2.0)])
    errs = []
    for k in range(T):
        for agent, sl in parts:
            view = {f: getattr(obs, f)[sl] for f in ("q", "qd", "v", "vd", "visible")}
            tau[sl] = agent.step(view)
        obs = sim.step(tau)
        q_min, q_max = torch.minimum(q_min, obs.q_true), torch.maximum(q_max, obs.q_true)
        err = torch.cat([(obs.q_true[:J] - q_goals).abs().max(-1).values,
                         (obs.v_true[J:] - v_goals).norm(dim=-1)])     # clean pixel of q_true
        errs.append(err)
        inside = err < tol
        now = torch.tensor((k + 1) * 1e-3, dtype=DT)
        settle = torch.where(inside, torch.where(settle.isnan(), now, settle), settle.new_tensor(float("nan")))
        if stop_when_settled and k % 50 == 0 and bool((~settle.isnan()).all()) and \
                bool(((now - settle) > hold * 1e-3).all()):
            break
    errs = torch.stack(errs)
    final = errs[-100:].mean(0)                         # mean error over the last 0.1 s
    margin = torch.minimum(q_min - arm.q_lower, arm.q_upper - q_max).min(-1).values
    diverged = torch.cat([a.diverged for a, _ in parts])
    return dict(final=final, final_max=errs[-100:].max(0).values, settle=settle, margin=margin,
                t_end=(k + 1) * 1e-3, diverged=diverged, J=J)


def summary(name, r):
    J = r["J"]
    f, s = r["final"], r["settle"]
    out = f"\n{name} (t_end {r['t_end']:.2f} s):"
    if J:
        out += (f" joint goals {int((f[:J] < 0.01).sum())}/{J} within 0.01 rad, final err max "
                f"{f[:J].max():.2e} rad, settle max {s[:J].max():.2f} s")
    if f.shape[0] > J:
        out += (f"; image goals {int((f[J:] < 2).sum())}/{f.shape[0] - J} within 2 px, final err "
                f"max {f[J:].max():.2f} px, settle max {s[J:].max():.2f} s")
    out += f"; min margin to the joint limits {r['margin'].min():.3f} rad"
    print(out)


def random_goals(arm, g_v, n_joint, n_image, seed=0):
    gen = torch.Generator().manual_seed(seed)
    lo, hi = 0.8 * arm.q_lower, 0.8 * arm.q_upper       # reachable: inside the limits
    qj = lo + (hi - lo) * torch.rand(n_joint, 2, generator=gen, dtype=DT)
    qi = lo + (hi - lo) * torch.rand(n_image, 2, generator=gen, dtype=DT)
    with torch.no_grad():
        return qj, g_v(qi)


@slow
def test_reach_paper_goal_fig6(world):
    """q* = [0.1, -0.1], come to rest: within 0.01 rad in < 5 s, never at a joint limit."""
    q_goal = torch.tensor([[0.1, -0.1]], dtype=DT)
    r = reach(world, q_goal, q_goal.new_zeros(0, 2), stop_when_settled=True)
    summary("reach q*=[0.1,-0.1]", r)
    assert not r["diverged"].any()
    assert r["final"][0] < 0.01 and r["settle"][0] < 5.0
    assert r["margin"].min() > 0


@slow
@pytest.mark.parametrize("noisy", [False, True], ids=["noise_free", "noisy"])
def test_reach_random_joint_and_image_goals(world, noisy):
    """20 random joint goals (0.01 rad) and 10 image goals (2 px) in one batch, within 5 s
    (the run stops once every arm has stayed inside its tolerance for 0.3 s)."""
    arm, cam, g_v, h = world
    qj, vi = random_goals(arm, g_v, 20, 10)
    noise = sim_mod.SensorNoise(q=0.01, qd=0.05, v=1.0) if noisy else None
    r = reach(world, qj, vi, noise=noise, stop_when_settled=True, agent_cls=fast_agent)
    summary(f"attractor prior, {'noisy' if noisy else 'noise-free'}", r)
    assert not r["diverged"].any()
    assert (r["final"][:20] < 0.01).all()
    assert (r["final"][20:] < 2.0).all()
    assert (r["margin"] > 0).all()


@slow
def test_static_prior_form_fails_as_documented(world):
    """The paper's reading (static prior on mu) beside the default: it reaches no goal."""
    arm, cam, g_v, h = world
    qj, vi = random_goals(arm, g_v, 20, 0)
    qj = torch.cat([torch.tensor([[0.1, -0.1]], dtype=DT), qj[:9]])
    r = reach(world, qj, qj.new_zeros(0, 2), form="static", T=3000,   # 3 s: the arms are on their stops by then
              agent_cls=fast_agent)
    summary("static prior on mu, noise-free", r)
    print(f"static prior: diverged {int(r['diverged'].sum())}/{len(qj)}, final errors {r['final'].tolist()}")
    # the failure the README documents (and the reason the attractor form is the default): no
    # goal reached, the arms far from their goals (1.3-2.3 rad when measured)
    assert int((r["final"] < 0.01).sum()) == 0
    assert float(r["final"].median()) > 0.5
