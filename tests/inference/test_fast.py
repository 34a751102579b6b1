"""The compiled agent (torch_aif.inference.fast) computes the eager agent's numbers.

Each compile costs seconds (inductor backend) to tens of seconds (dynamo backend) on 2 CPU
cores, so the compiled agents are built once per module (inductor: float64 with every feature on
at batch (3,), float32 at batch (); dynamo: float32 with guard skipping) and the comparisons run
over a sequence of steps in the control loop. Bad-input tests fail in the eager validation
before anything is compiled.

The module-scoped runs are shared, so no test may change them for the next one: each run's
results (rows of the control loop and a snapshot of the agents' end state) are recorded when the
fixture is built, and a test that steps the shared agents on (new config values, goals) does so
under ``_scratch``: the agents get their own copy of the config (``dataclasses.replace``), and
their config, goals and belief state are put back afterwards. The compiled graphs stay with the
agents (a restored config has the values of the original, so it finds its graph again).
"""
import dataclasses
from contextlib import contextmanager

import pytest
import torch
from torch import nn

from torch_aif.inference import ActiveInferenceAgent, AgentConfig
from torch_aif.inference.fast import SCALAR_LOOP_OPTIONS, FastAgent, compile_agent

N_STEPS = 25


def _mlp(d_in, d_out, seed, dtype, hidden=16):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                         nn.Linear(hidden, d_out)).to(dtype)


def _models(dtype):
    """2-layer tanh MLPs for g_v (2 -> 2) and h (6 -> 2)."""
    return _mlp(2, 2, 1, dtype), _mlp(6, 2, 2, dtype)


def _observations(batch, dtype, steps, seed=0):
    """A deterministic observation stream, with a NaN sample and camera drop-outs in it."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for t in range(steps):
        o = {k: 0.3 * torch.randn(*batch, 2, generator=g, dtype=torch.float64).to(dtype)
             for k in ("q", "qd")}
        o["v"] = (300 * torch.randn(*batch, 2, generator=g, dtype=torch.float64)).to(dtype)
        o["vd"] = (30 * torch.randn(*batch, 2, generator=g, dtype=torch.float64)).to(dtype)
        vis = torch.ones(batch, dtype=torch.bool)
        if t % 3 == 1:
            vis = torch.zeros(batch, dtype=torch.bool) if batch == () else vis.index_fill(0, torch.tensor([0]), False)
        o["visible"] = vis
        if t == 4:
            o["q"] = o["q"].clone()
            o["q"][(..., 0)] = float("nan")       # dropped sample: the belief must stay finite
        out.append(o)
    return out


def _run_pair(dtype, batch, cfg, **fast_options):
    g_v, h = _models(dtype)
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg, **fast_options)
    for ag in (eager, fast):
        ag.reset(torch.full((*batch, 2), 0.2, dtype=dtype))
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=dtype))
    rows = []
    for obs in _observations(batch, dtype, N_STEPS):
        a_e, a_f = eager.step(obs), fast.step(obs)
        rows.append((a_e, a_f, eager.state, fast.state, eager.free_energy, fast.free_energy))
    # the end state as the run left it (read by the tests instead of the live, shared agents)
    end = {"offset_e": eager.goals[0].offset.clone(), "offset_f": fast.goals[0].offset.clone(),
           "offset_f_is_e": fast.goals[0].offset is eager.goals[0].offset,
           "mu_f": fast.state.mu.clone(), "diverged_f": fast.diverged.clone(),
           "action_f": fast.action.clone()}
    return eager, fast, rows, end


_SCRATCH_FIELDS = ("config", "goals", "state", "_limit", "_steps")


@contextmanager
def _scratch(*agents, **config_changes):
    """Let a test step module-scoped agents on without changing them for the next test: the
    agents share one *copy* of their config (with ``config_changes``), and their config, goals,
    belief state, torque limit and step count are restored on exit. ``set_goal`` makes new goal
    objects, so the saved goals are never written to while the test runs."""
    saved = [{k: getattr(ag, k) for k in _SCRATCH_FIELDS} for ag in agents]
    cfg = dataclasses.replace(agents[0].config, **config_changes)
    assert cfg is not agents[0].config
    for ag in agents:
        ag.config = cfg
    try:
        yield cfg
    finally:
        for ag, fields in zip(agents, saved):
            for k, v in fields.items():
                setattr(ag, k, v)


def _one_thread(fn, *args, **kwargs):
    """Build with one torch thread, as the suite's autouse fixture runs the tests (module-scoped
    fixtures run before it): Dynamo guards the thread count, so a mismatch would recompile."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return fn(*args, **kwargs)
    finally:
        torch.set_num_threads(old)


@pytest.fixture(scope="module")
def run64():
    cfg = AgentConfig(torque_limit=[2.0, 2.0], action_sensory="forward", n_iter=2)
    return _one_thread(_run_pair, torch.float64, (3,), cfg)


@pytest.fixture(scope="module")
def run32():
    return _one_thread(_run_pair, torch.float32, (), AgentConfig(torque_limit=[2.0, 2.0]))


@pytest.fixture(scope="module")
def run32_dynamo():
    # the torch.compile backend with the opt-in guard skipping (one compile serves both checks)
    return _one_thread(_run_pair, torch.float32, (), AgentConfig(torque_limit=[2.0, 2.0]),
                       backend="dynamo", skip_guards=True)


def _assert_rows_close(rows, rtol, atol):
    for t, (a_e, a_f, s_e, s_f, F_e, F_f) in enumerate(rows):
        assert a_f.dtype == a_e.dtype and a_f.shape == a_e.shape
        torch.testing.assert_close(a_f, a_e, rtol=rtol, atol=atol, msg=lambda m: f"step {t} action: {m}")
        for name in ("mu", "mu1", "mu2", "a"):
            torch.testing.assert_close(getattr(s_f, name), getattr(s_e, name), rtol=rtol, atol=atol,
                                       msg=lambda m: f"step {t} {name}: {m}")
        assert torch.equal(s_f.diverged, s_e.diverged)
        assert F_f.keys() == F_e.keys()
        for k in F_e:
            torch.testing.assert_close(F_f[k], F_e[k], rtol=rtol, atol=atol,
                                       msg=lambda m: f"step {t} F[{k}]: {m}")


@pytest.mark.slow
def test_fast_equals_eager_float64(run64):
    eager, fast, rows, end = run64
    _assert_rows_close(rows, rtol=1e-10, atol=1e-10)
    # the run really exercised the action path (not a trivially zero action), stayed finite
    assert rows[-1][0].abs().max() > 1e-3
    assert torch.isfinite(end["mu_f"]).all() and not end["diverged_f"].any()
    # the joint goal's integral offset (an input of the compiled step, moved after each step)
    # ran too: joint 1 starts 0.1 rad from its goal, inside the band
    off_e, off_f = end["offset_e"], end["offset_f"]
    assert not end["offset_f_is_e"] and bool((off_e[..., 0] != 0).all())
    torch.testing.assert_close(off_f, off_e, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_fast_equals_eager_float32(run32):
    eager, fast, rows, end = run32
    # float32: the compiled graph fuses and reorders sums, so agreement is to float32 rounding
    # amplified by the stiff mu2 update (k2 dt = 20) over the run
    _assert_rows_close(rows, rtol=1e-4, atol=1e-4)
    assert end["action_f"].dtype == torch.float32 and end["action_f"].shape == (2,)
    assert rows[-1][0].abs().max() > 1e-3


@pytest.mark.slow
def test_dynamo_backend_equals_eager_float32(run32_dynamo):
    eager, fast, rows, _ = run32_dynamo
    assert fast.backend == "dynamo" and fast.skip_guards
    _assert_rows_close(rows, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("which", ["run32", "run32_dynamo"])
@pytest.mark.slow
def test_config_and_goal_changes_reach_the_graph(which, request):
    # a changed config value or goal gain must reach the compiled step: the inductor backend's
    # key (and, with guards skipped, the dynamo backend's key) changes, so it traces anew
    eager, fast, _, _ = request.getfixturevalue(which)
    obs = _observations((), torch.float32, 2, seed=7)
    shared_cfg = fast.config
    with _scratch(eager, fast, gn_gain=3e3) as cfg:      # (the two agents share one config copy)
        assert cfg.gn_gain == 3e3 and shared_cfg.gn_gain != 3e3
        for ag in (eager, fast):
            ag.set_goal(q_star=torch.tensor([0.2, 0.0]))
            ag.goals[0].kp = 9.0
        for o in obs:
            torch.testing.assert_close(fast.step(o), eager.step(o), rtol=1e-4, atol=1e-4)
    assert fast.config is shared_cfg and eager.config is shared_cfg and shared_cfg.gn_gain != 3e3


@pytest.mark.slow
def test_goal_change_and_compile_agent_share_state(run64):
    eager, fast, _, _ = run64
    # a new target value (same form and gains) reuses the compiled graph and matches eager
    n_graphs = len(fast._graphs)
    with _scratch(eager, fast):
        for ag in (eager, fast):
            ag.set_goal(q_star=torch.tensor([-0.3, 0.4], dtype=torch.float64))
        obs = _observations((3,), torch.float64, 3, seed=5)
        for o in obs:
            torch.testing.assert_close(fast.step(o), eager.step(o), rtol=1e-10, atol=1e-10)
        assert len(fast._graphs) == n_graphs
        twin = compile_agent(eager)
        assert twin.g_v is eager.g_v and twin.h is eager.h and twin.state is eager.state


@pytest.mark.slow
def test_bad_input_raises_before_compiling(run64):
    _, fast, _, _ = run64
    good = _observations((3,), torch.float64, 1)[0]
    with pytest.raises(ValueError, match="observation.q"):
        fast.step({**good, "q": torch.zeros(4, 2, dtype=torch.float64)})
    with pytest.raises(ValueError, match="visible"):
        fast.step({**good, "visible": torch.ones(5, dtype=torch.bool)})
    with pytest.raises(ValueError, match="applied_action"):
        fast.step(good, applied_action=torch.zeros(2))
    with pytest.raises(TypeError, match="observation"):
        fast.step(None)
    with pytest.raises(TypeError, match="ActiveInferenceAgent"):
        compile_agent(object())
    fresh = FastAgent(*_models(torch.float64))
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(good)



# ---------------------------------------------------------------------------------------------
# inductor backend: what its static key must see, and what it cannot trace
# ---------------------------------------------------------------------------------------------
def _pair64(batch=(3,), **fast_options):
    g_v, h = _models(torch.float64)
    cfg = AgentConfig(torque_limit=[2.0, 2.0])
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg, **fast_options)
    for ag in (eager, fast):
        ag.reset(torch.full((*batch, 2), 0.2, dtype=torch.float64))
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=torch.float64))
    return eager, fast


def _steps_match(eager, fast, obs_list, tol=1e-10):
    for o in obs_list:
        torch.testing.assert_close(fast.step(o), eager.step(o), rtol=tol, atol=tol)


@pytest.mark.slow
def test_inplace_learning_and_new_parameters_are_seen():
    eager, fast = _one_thread(_pair64)
    obs = _observations((3,), torch.float64, 6, seed=3)
    _one_thread(_steps_match, eager, fast, obs[:2])
    assert len(fast._graphs) == 1
    with torch.no_grad():                          # an optimizer step: values change in place
        for p in fast.h.parameters():
            p.add_(0.05 * torch.randn_like(p))
    _one_thread(_steps_match, eager, fast, obs[2:4])
    assert len(fast._graphs) == 1                  # in-place updates need no new graph
    # a reassigned parameter (same shape): the registration hook makes the agent re-read the
    # models, so the step uses the new tensor (old one no longer referenced by the graph inputs)
    fast.h[0].weight = nn.Parameter(torch.randn_like(fast.h[0].weight))
    _one_thread(_steps_match, eager, fast, obs[4:])


@pytest.mark.slow
def test_gp_predictors_trace_and_keep_matching_while_the_support_set_changes():
    # the GP's prediction cache is fixed-capacity buffers written in place (weight 0 beyond the
    # support), so its forward traces; insertions between steps change n_support and the cache
    # values, never a shape: the same graph keeps giving the eager agent's numbers
    from torch_aif.learners import make_predictor
    torch.manual_seed(0)
    g_v = make_predictor("gp", 2, 2, max_support=40, warmup=20, refit_first=10).double()
    h = make_predictor("gp", 6, 2, max_support=40, warmup=20, refit_first=10).double()
    x2, x6 = torch.randn(30, 2, dtype=torch.float64), torch.randn(30, 6, dtype=torch.float64)
    g_v.update(x2, torch.sin(x2))
    h.update(x6, torch.tanh(x6[:, :2]))
    m0 = (int(g_v.n_support), int(h.n_support))
    assert 0 < m0[0] < 40 and 0 < m0[1] < 40
    cfg = AgentConfig(torque_limit=[2.0, 2.0])
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg)
    for ag in (eager, fast):
        ag.reset(torch.full((3, 2), 0.2, dtype=torch.float64))
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=torch.float64))
    obs = _observations((3,), torch.float64, 4, seed=7)
    _one_thread(_steps_match, eager, fast, obs[:2])
    y2, y6 = torch.randn(30, 2, dtype=torch.float64), torch.randn(30, 6, dtype=torch.float64)
    g_v.update(y2, torch.sin(y2) + 0.3)
    h.update(y6, torch.tanh(y6[:, :2]) - 0.2)
    assert (int(g_v.n_support), int(h.n_support)) != m0
    _one_thread(_steps_match, eager, fast, obs[2:])
    assert len(fast._graphs) == 1


@pytest.mark.slow
def test_noncontiguous_observation_and_large_batch_blas_path():
    # batch 12 > small_gemm_rows: the products stay BLAS calls; a transposed (non-contiguous)
    # observation has other strides, which are part of the key (Inductor's size asserts are off)
    eager, fast = _one_thread(_pair64, batch=(12,), small_gemm_rows=4)
    obs = _observations((12,), torch.float64, 3, seed=4)
    _one_thread(_steps_match, eager, fast, obs[:2])
    o = dict(obs[2])
    o["q"] = o["q"].t().contiguous().t()
    assert not o["q"].is_contiguous()
    _one_thread(_steps_match, eager, fast, [o])
    assert len(fast._graphs) == 2
    # large batch: heap buffers (with Inductor's reuse), not the stack
    assert not any(e.stack_allocation for e in fast._graphs.values())


@pytest.mark.slow
def test_learner_predictor_traces_and_keeps_matching_while_learning():
    from torch_aif.learners import make_predictor
    torch.manual_seed(0)
    g_v = make_predictor("mlp", 2, 2, hidden=(16, 16)).double()
    h = make_predictor("mlp", 6, 2, hidden=(16, 16), warmup=32).double()
    cfg = AgentConfig(torque_limit=[2.0, 2.0])
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg)
    for ag in (eager, fast):
        ag.reset(torch.full((2,), 0.2, dtype=torch.float64))
    obs = _observations((), torch.float64, 4, seed=6)
    _one_thread(_steps_match, eager, fast, obs[:2])
    x = torch.randn(64, 6, dtype=torch.float64)
    w0 = h.net[0].weight.clone()
    h.update(x, torch.tanh(x[:, :2]))              # Adam steps and normalizer statistics
    assert not torch.equal(w0, h.net[0].weight)
    _one_thread(_steps_match, eager, fast, obs[2:])
    assert len(fast._graphs) == 1


class _BranchyModel(nn.Module):
    """Branches in Python on a buffer's value: cannot be traced with fake tensors."""

    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(6, 2).double()
        self.register_buffer("gain", torch.ones((), dtype=torch.float64))

    def forward(self, x):
        return self.lin(x) * (2.0 if float(self.gain) > 0 else 1.0)


def test_untraceable_model_names_the_dynamo_backend():
    g_v, _ = _models(torch.float64)
    fast = FastAgent(g_v=g_v, h=_BranchyModel(), config=AgentConfig())
    fast.reset(torch.zeros(2, dtype=torch.float64))
    with pytest.raises(RuntimeError, match="backend='dynamo'"):
        fast.step(_observations((), torch.float64, 1)[0])


def test_backend_options_are_checked():
    g_v, h = _models(torch.float32)
    with pytest.raises(ValueError, match="backend"):
        FastAgent(g_v=g_v, h=h, backend="xla")
    with pytest.raises(ValueError, match="dynamo"):
        FastAgent(g_v=g_v, h=h, skip_guards=True)
    with pytest.raises(ValueError, match="small_gemm_rows"):
        FastAgent(g_v=g_v, h=h, small_gemm_rows=-1)


@pytest.mark.slow
def test_image_goal_and_sensory_action_path_match_eager():
    # the image goal differentiates through the damped pseudo-inverse of J_gv (spd_solve) and
    # the sensory action path through a one-step prediction: both traced and fused
    g_v, h = _models(torch.float64)
    cfg = AgentConfig(torque_limit=[2.0, 2.0], action_sensory="forward")
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg)
    for ag in (eager, fast):
        ag.reset(torch.full((2, 2), 0.2, dtype=torch.float64))
        ag.set_goal(v_star=torch.tensor([310.0, 250.0], dtype=torch.float64))
    _one_thread(_steps_match, eager, fast, _observations((2,), torch.float64, 6, seed=8))
    assert set(fast.free_energy) == set(eager.free_energy)


@pytest.mark.slow
def test_analytic_models_trace_and_match_eager():
    # the ground-truth models: h holds its inertial parameters as buffers (graph inputs), g_v a
    # pytorch-kinematics chain whose constant tensors are baked into the graph
    from torch_aif.learners import analytic_g_v, analytic_h
    from torch_aif.robot import DEFAULT_URDF, Arm, default_camera
    arm = Arm.from_urdf(DEFAULT_URDF, dtype=torch.float64)
    g_v, h = analytic_g_v(arm, default_camera(arm)), analytic_h(arm)
    cfg = AgentConfig(torque_limit=[5.0, 5.0])
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    # without Inductor's SIMD vectorisation (SCALAR_LOOP_OPTIONS: the same operations as scalar
    # loops; this graph compiles in about half the time, docs/perf_notes.md); the vectorised
    # code generation is compared with eager by the MLP tests above
    fast = FastAgent(g_v=g_v, h=h, config=cfg, options=SCALAR_LOOP_OPTIONS)
    for ag in (eager, fast):
        ag.reset(torch.full((2, 2), 0.2, dtype=torch.float64))
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=torch.float64))
    _one_thread(_steps_match, eager, fast, _observations((2,), torch.float64, 4, seed=9))


# ---------------------------------------------------------------------------------------------
# inductor backend, call path: stack-allocated intermediates, the unwrapped compiled call
# ---------------------------------------------------------------------------------------------
def _history(agent, obs_list):
    """Step through ``obs_list`` keeping what a caller keeps (actions, beliefs, F), plus copies."""
    kept, copies = [], []
    for o in obs_list:
        agent.step(o)
        items = [*agent.state[:4], agent.free_energy["total"]]   # mu, mu1, mu2, a, F
        kept.append(items)
        copies.append([t.clone() for t in items])
    return kept, copies


@pytest.mark.parametrize("batch", [(), (3,)])
@pytest.mark.slow
def test_outputs_are_fresh_tensors_every_step(batch):
    # Inductor's stack-allocating C++ wrapper, as shipped, returns graph outputs through one
    # thread-local tensor per output: step t+1 would overwrite the action and belief of step t
    # (and, fed back as inputs, give wrong numbers). FastAgent's wrapper must return new tensors.
    eager, fast = _one_thread(_pair64, batch=batch)
    obs = _observations(batch, torch.float64, 6, seed=11)
    kept, copies = _one_thread(_history, fast, obs)
    entry = fast._last_entry
    assert entry.stack_allocation and entry.raw is not None   # the fast path is the one tested
    for t, (items, snap) in enumerate(zip(kept, copies)):
        for x, y in zip(items, snap):
            assert torch.equal(x, y), f"step {t}: a kept output changed after later steps"
    ptrs = [x.untyped_storage().data_ptr() for items in kept for x in items[:4]]
    assert len(set(ptrs)) == len(ptrs)
    kept_e, _ = _one_thread(_history, eager, obs)
    for items, items_e in zip(kept, kept_e):
        for x, y in zip(items, items_e):
            torch.testing.assert_close(x, y, rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_stack_and_heap_builds_agree_and_the_wrapper_registration_is_restored():
    from torch._inductor.codegen import common
    common.init_backend_registration()
    before = common.device_codegens["cpu"].cpp_wrapper_codegen
    obs = _observations((), torch.float64, 5, seed=12)
    eager, stack = _one_thread(_pair64, batch=())
    _, heap = _one_thread(_pair64, batch=(), options={"aot_inductor.allow_stack_allocation": False})
    _one_thread(_steps_match, eager, stack, obs)
    for o in obs:
        _one_thread(heap.step, o)
    assert stack._last_entry.stack_allocation and not heap._last_entry.stack_allocation
    torch.testing.assert_close(heap.state.mu, stack.state.mu, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(heap.action, stack.action, rtol=1e-12, atol=1e-12)
    assert common.device_codegens["cpu"].cpp_wrapper_codegen is before


@pytest.mark.slow
def test_aliased_inputs_on_the_first_call_are_not_compiled_as_aliases():
    # the first (compiling) observation passes one tensor as q and qd, and as v and vd; later
    # ones pass distinct tensors: the graph must not have been specialised on the aliasing
    eager, fast = _one_thread(_pair64, batch=(3,))
    obs = _observations((3,), torch.float64, 4, seed=13)
    first = dict(obs[0])
    first["qd"], first["vd"] = first["q"], first["v"]
    _one_thread(_steps_match, eager, fast, [first, *obs[1:]])


@pytest.mark.slow
def test_graph_with_lifted_constants_keeps_the_wrapped_call():
    # analytic h holds its inertial parameters as buffers and g_v's kinematic-chain constants
    # are baked into the graph; the unwrapped call is taken only when AOT autograd passes the
    # agent's inputs through unchanged
    from torch_aif.learners import analytic_g_v, analytic_h
    from torch_aif.robot import DEFAULT_URDF, Arm, default_camera
    arm = Arm.from_urdf(DEFAULT_URDF, dtype=torch.float64)
    g_v, h = analytic_g_v(arm, default_camera(arm)), analytic_h(arm)
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=AgentConfig())
    fast = FastAgent(g_v=g_v, h=h, config=AgentConfig())
    for ag in (eager, fast):
        ag.reset(torch.full((2,), 0.2, dtype=torch.float64))
    _one_thread(_steps_match, eager, fast, _observations((), torch.float64, 3, seed=14))
    entry = fast._last_entry
    n_lifted = len(list(entry.graph.buffers())) + len(list(entry.graph.parameters()))
    assert (entry.raw is None) == (n_lifted > 0)


@pytest.mark.slow
def test_precision_switch_and_thread_count_reach_the_graph():
    # the config part of the key is cached between steps (torch_aif.inference.epoch); a term
    # switched off in place and a new torch thread count must still give a new graph
    eager, fast = _one_thread(_pair64, batch=())
    obs = _observations((), torch.float64, 4, seed=15)
    _one_thread(_steps_match, eager, fast, obs[:1])
    eager.precisions.enabled["vd"] = False      # the two agents have their own Precisions
    fast.precisions.enabled["vd"] = False
    _one_thread(_steps_match, eager, fast, obs[1:2])
    assert len(fast._graphs) == 2
    old = torch.get_num_threads()
    torch.set_num_threads(2 if old == 1 else 1)
    try:
        _steps_match(eager, fast, obs[2:3])
    finally:
        torch.set_num_threads(old)
    assert len(fast._graphs) == 3
    _one_thread(_steps_match, eager, fast, obs[3:])
    assert len(fast._graphs) == 3                # back to one thread: the first graphs again


@pytest.mark.slow
def test_non_finite_efference_copy_is_dropped_like_eager():
    eager, fast = _pair64((3,))
    obs_list = _observations((3,), torch.float64, 6)
    for o in obs_list:
        tau = eager.action.clone()
        tau[0, 1] = float("nan")
        a_e = eager.step(o, applied_action=tau)
        a_f = fast.step(o, applied_action=tau)
        assert torch.allclose(a_e, a_f, rtol=1e-10, atol=1e-10)
    assert torch.equal(fast.diverged, eager.diverged) and not eager.diverged[0]


@pytest.mark.slow
def test_redundant_image_goal_with_rest_posture_matches_eager():
    # 3 joints, a 2-D pixel goal: the null-space pull toward the rest posture is traced, and the
    # rest posture is a graph input (new values reach the compiled step without a recompile)
    g_v, h = _mlp(3, 2, 3, torch.float64), _mlp(9, 3, 4, torch.float64)
    cfg = AgentConfig(torque_limit=[2.0, 2.0, 2.0])
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg, options=SCALAR_LOOP_OPTIONS)   # compile time, as above
    g = torch.Generator().manual_seed(5)
    obs = [{"q": 0.3 * torch.randn(2, 3, generator=g, dtype=torch.float64),
            "qd": 0.3 * torch.randn(2, 3, generator=g, dtype=torch.float64),
            "v": torch.randn(2, 2, generator=g, dtype=torch.float64),
            "vd": torch.randn(2, 2, generator=g, dtype=torch.float64),
            "visible": torch.ones(2, dtype=torch.bool)} for _ in range(6)]
    for rest in (torch.tensor([0.1, 0.2, -0.3], dtype=torch.float64),
                 torch.tensor([[0.5, -0.2, 0.0], [0.0, 0.3, 0.3]], dtype=torch.float64)):
        for ag in (eager, fast):
            ag.reset(torch.full((2, 3), 0.2, dtype=torch.float64))
            ag.set_goal(v_star=torch.tensor([0.3, -0.2], dtype=torch.float64), rest=rest)
        _one_thread(_steps_match, eager, fast, obs)
    assert len(fast._graphs) == 2          # (3,) and (2, 3) rest layouts; not one per value


def test_inductor_entry_points_detect_another_signature(monkeypatch):
    import torch._inductor.compile_fx as cfx
    from torch_aif.inference.fast import _inductor_entry_points
    gm = torch.fx.symbolic_trace(nn.Linear(2, 2))
    assert _inductor_entry_points(gm, [torch.zeros(1, 2)], {})[0] is cfx.compile_fx   # torch 2.13
    monkeypatch.setattr(cfx, "compile_fx", lambda model: model)
    with pytest.raises(TypeError):
        _inductor_entry_points(gm, [torch.zeros(1, 2)], {})


@pytest.mark.slow
def test_public_fallback_when_inductor_internals_differ(monkeypatch):
    """Inductor's entry points missing or with another signature (as in another torch): the step
    is compiled by the public ``torch.compile`` instead, with a warning, and the numbers agree."""
    from torch_aif.inference import fast as fast_mod

    def internals_differ(*args):
        raise ImportError("cannot import name 'compile_fx_inner' from 'torch._inductor.compile_fx'")
    monkeypatch.setattr(fast_mod, "_inductor_entry_points", internals_differ)
    with pytest.warns(RuntimeWarning, match="Inductor internals differ.*public torch.compile"):
        eager, fast, rows, _ = _one_thread(_run_pair, torch.float64, (2,),
                                           AgentConfig(torque_limit=[2.0, 2.0], n_iter=2))
    assert len(fast._graphs) >= 1 and all(e.raw is None for e in fast._graphs.values())
    _assert_rows_close(rows, rtol=1e-9, atol=1e-10)
    assert rows[-1][0].abs().max() > 1e-3


@pytest.mark.slow
def test_implicit_scheme_traces_and_matches_eager():
    # the Gauss-Newton curvature (a vmap over the VJP of every standardised error), the 6 x 6
    # Cholesky solve and the model's jerk in the prediction, traced; tolerance: the solve's
    # matrix has entries up to dt' k2 |H| (k2 = 2e4), and the action multiplies by dt gn_gain.
    # Scalar loops (SCALAR_LOOP_OPTIONS): in one clean-clone CI run the default options' build of
    # this graph failed ("'at::vec' has not been declared" in its first, vectorised kernel,
    # compiled against Inductor's precompiled header); it compiled alone and in this file with
    # a cold cache. The Python wrapper (cpp_wrapper off) fails on this graph with "mm(): functions
    # with out=... arguments don't support automatic differentiation"
    g_v, h = _models(torch.float64)
    cfg = AgentConfig(torque_limit=[2.0, 2.0], scheme="implicit", predict_jerk=True, n_iter=2)
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg, options=SCALAR_LOOP_OPTIONS)
    for ag in (eager, fast):
        ag.reset(torch.full((2, 2), 0.2, dtype=torch.float64))
        ag.set_goal(v_star=torch.tensor([310.0, 250.0], dtype=torch.float64))
    _one_thread(_steps_match, eager, fast, _observations((2,), torch.float64, 6, seed=8), tol=1e-7)
