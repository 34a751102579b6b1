"""A compiled agent: the library's own pure step (:func:`~torch_aif.inference.agent.agent_step`), compiled.

Nothing here re-implements the math. :func:`fast_step` is the readable path's own code
(``as_sensor_sample`` -> ``Precisions.values`` -> ``agent_step``) gathered into one function of
tensors, and :class:`FastAgent` runs a compiled version of it instead of calling it eagerly. The
compiled step computes the same numbers as :class:`ActiveInferenceAgent` (to rounding;
``tests/inference/test_fast.py`` checks float64 and float32).

Why compile (measured in ``bench/bench_agent.py``, ``docs/perf_notes.md``): at small batch one
eager step is a few hundred tiny ATen calls through ``torch.func``'s dispatcher layers (grad
over a double-VJP, a batched VJP for ``dh/da``), so its cost is Python and dispatch overhead, not
arithmetic (~1.4e5 FLOP per arm).

Two backends, same step:

* ``backend="inductor"`` (default): the step is traced once per static key by
  ``make_fx`` (fake tensors) to a flat ATen graph -- the ``torch.func`` transforms are traced
  away -- with the models' parameters and buffers as graph *inputs* (through
  ``torch.func.functional_call``, so in-place learning is seen), and the graph is compiled by
  Inductor (``torch._inductor.compile``). On CPU, matrix products with at most
  ``small_gemm_rows`` rows per product (all of them at batch 1) are decomposed into
  broadcast-multiply-sum loops while tracing, so Inductor fuses the *whole* step into a single
  C++ kernel instead of ~30 BLAS calls. The call then runs without Dynamo: no guards, no
  graph-break machinery; the agent itself keys the compiled graphs (see "What is a static key").
  At small batch on CPU the kernel's intermediate buffers live on the C stack (Inductor's
  ``aot_inductor.allow_stack_allocation``, through a wrapper class of ours that keeps graph
  *outputs* on the heap, :func:`_stack_wrapper_class`), and the compiled function is called
  without AOT autograd's runtime wrappers when those provably pass inputs and outputs through
  (:meth:`TracedStep._raw_callable`). Every new graph is checked to return fresh tensors, i.e.
  none sharing memory with its inputs or with the previous call's outputs.
* ``backend="dynamo"``: ``torch.compile(fast_step, fullgraph=True)``, Dynamo's guards check every
  call (safe against any change, ~4-6x slower at batch 1 here). ``skip_guards=True`` skips the
  guard evaluation under the agent's own key (opt-in, see :class:`FastAgent`).

What is a static key (``backend="inductor"``): the graph is specialized on, and looked up by,
the observation/belief layout (which fields are present, shapes, dtypes, device), every
``AgentConfig`` field, the goals' type, form, gains and target layout, the enabled precisions,
the torque limit's layout, the torch thread count, and the models' structure (for each of
``g_v``, ``h`` and the precisions: the names, shapes, dtypes and devices of all parameters and
buffers, and each submodule's type, ``training`` flag and plain ``int/float/bool/str``
attributes). The structure is re-read whenever any ``nn.Module`` in the process registers or
reassigns a parameter, buffer or submodule (PyTorch's global registration hooks); in-place
updates of parameter and buffer *values* (an optimizer step, ``load_state_dict``) need nothing,
since they are graph inputs. Not seen: a change of a model's plain Python attribute that is not
accompanied by such a registration (call :meth:`FastAgent.retrace` after one), and tensors a
model holds outside its parameters and buffers (the constants of a pytorch-kinematics chain,
say): they are baked into the graph as constants, so an in-place change of one is not seen
either (``retrace()``). A model that
branches in Python on tensor *values* (``int(buffer)``, as the LWPR predictor does) cannot be
traced with fake tensors; the agent says so and ``backend="dynamo"`` serves it. The GP predictor
traces: its prediction cache is buffers of the support set's full capacity, written in place
(weight 0 in the unused slots), so insertions and refits change values, never shapes.

CONVENTIONS
-----------
* Shapes as in :class:`ActiveInferenceAgent`: belief and action ``(..., n)``, observation fields
  ``q, qd (..., n)``, ``v, vd (..., d_v)``, ``visible (...)``.
* One compiled graph per static key; a change compiles a new one (seconds), not an error.
  Changing a goal's *target values* does not recompile; changing its form or gains does. A
  joint goal's integral offset (``JointGoal.offset``, moved in place after every step by
  ``_commit``, as in the eager agent) is one of those inputs.
* Validation (shapes, dtypes) runs eagerly with the library's own checks whenever the layout of
  the observation changes, so bad input raises the same ``ValueError``/``TypeError`` as the eager
  agent; NaN samples are dropped inside the compiled graph exactly as in the eager one.
"""
from __future__ import annotations

import contextlib
import copy
import functools
import inspect
import threading
import types
import warnings
from collections.abc import Mapping
from typing import Optional

import torch
from torch import nn
from torch.fx.experimental.proxy_tensor import make_fx

from .agent import ActiveInferenceAgent, AgentConfig, AgentState, agent_step
from .epoch import SETTINGS_EPOCH
from .free_energy import Precisions, as_sensor_sample

Tensor = torch.Tensor

_FIELDS = ("q", "qd", "v", "vd", "visible")

#: Inductor options used by default (passed per compile: no global configuration changes).
#: ``allow_buffer_reuse=False`` works around an Inductor bug (torch 2.13, cf.
#: pytorch/pytorch#177261): with ``torch.func`` transforms inside the graph, a buffer holding an
#: ``_efficientzerotensor`` is reused as the ``out=`` of a GEMM and the call fails with
#: "ZeroTensors are immutable". ``cpp_wrapper=True`` generates the graph's driver code in C++
#: instead of Python (15-30 % less time per step at batch 1 in bench/bench_agent.py runs).
DEFAULT_INDUCTOR_OPTIONS = {"allow_buffer_reuse": False, "cpp_wrapper": True}


def fast_step(state: AgentState, q: Optional[Tensor], qd: Optional[Tensor], v: Optional[Tensor],
              vd: Optional[Tensor], visible: Optional[Tensor], applied: Optional[Tensor],
              precisions: Precisions, g_v, h, goals: tuple, cfg: AgentConfig,
              limit: Optional[Tensor]):
    """The eager agent's step as one function of tensors: ``-> (new_state, F (...), terms)``.

    Exactly what :meth:`ActiveInferenceAgent.step` computes after validation: clean the sample
    (:func:`as_sensor_sample` with ``check=False``: non-finite / invisible samples masked),
    read the precisions (``precisions(mu)``: :class:`Precisions` or anything called like it),
    and run :func:`agent_step`. This is the function both backends compile.
    """
    mu = state.mu
    obs = {"q": q, "qd": qd, "v": v, "vd": vd, "visible": visible}
    sample = as_sensor_sample(obs, mu.shape[-1], mu.shape[:-1], mu, check=False)
    prec = precisions(mu)
    return agent_step(state, sample, g_v, h, prec, goals, cfg, limit, applied)


def compile_step(mode: Optional[str] = None, dynamic: bool = False, options: Optional[dict] = None,
                 fullgraph: bool = True):
    """``torch.compile(fast_step, ...)``: same signature and results as :func:`fast_step`.

    Args:
        mode: ``torch.compile`` mode (``None``/"default", "max-autotune-no-cudagraphs",
            "reduce-overhead", ...). Mutually exclusive with ``options`` in ``torch.compile``,
            so a mode other than the default ignores ``options`` (including the
            ``allow_buffer_reuse=False`` work-around: such a mode may hit that Inductor bug).
        dynamic: ``True`` compiles one graph for all batch sizes (symbolic shapes).
        options: Inductor options (default :data:`DEFAULT_INDUCTOR_OPTIONS`).
        fullgraph: ``True`` makes any graph break an error instead of a silent slow path.
    """
    fn = _private_copy(fast_step)
    if mode not in (None, "default"):
        return torch.compile(fn, mode=mode, dynamic=dynamic, fullgraph=fullgraph)
    opts = dict(DEFAULT_INDUCTOR_OPTIONS if options is None else options)
    return torch.compile(fn, dynamic=dynamic, fullgraph=fullgraph, options=opts)


def _private_copy(fn):
    """``fn`` with its own code object.

    Dynamo keeps its cache of compiled graphs (and its recompile limit, 8) per code object, so
    without a copy every agent in a process would share one cache: two agents, or one agent at a
    few batch sizes and dtypes, would exhaust the limit and ``fullgraph=True`` would then raise.
    """
    code = fn.__code__.replace()
    return types.FunctionType(code, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)


def _layout(x):
    """Hashable description of one tensor argument (what a recompile / re-validation keys on)."""
    if x is None:
        return None
    if torch.is_tensor(x):
        return (x.shape, x.stride(), x.dtype, x.device)
    return type(x)


# ---------------------------------------------------------------------------------------------
# backend="inductor": trace to ATen once, compile with Inductor, call without Dynamo
# ---------------------------------------------------------------------------------------------
#: matrix products with at most this many rows per product are decomposed into fused loops (CPU)
SMALL_GEMM_ROWS = 8

BACKENDS = ("inductor", "dynamo")

#: Inductor options of the inductor backend (overridable per agent with ``options``). Shapes and
#: strides of every graph input are part of the agent's key, so Inductor's per-call size/stride
#: asserts are redundant and switched off. ``cpp_wrapper``: the graph's driver code (buffer
#: allocation, the kernel call) in C++ instead of Python. ``aot_inductor.allow_stack_allocation``
#: (CPU; Inductor applies it only while a graph's intermediates total <= 100 KB, i.e. at small
#: batch): the fused kernel's ~45 intermediate buffers live on the C stack instead of ~45 heap
#: allocations per call (batch 1: raw graph call ~32 -> ~15 us, docs/perf_notes.md).
_STACK_OPTION = "aot_inductor.allow_stack_allocation"
TRACED_INDUCTOR_OPTIONS = {"size_asserts": False, "cpp_wrapper": True, _STACK_OPTION: True}

#: ``FastAgent(..., options=SCALAR_LOOP_OPTIONS)``: Inductor's SIMD vectorisation off, the same
#: operations compiled as scalar C++ loops. On a large graph (the analytic models' RNEA, CRBA and
#: camera with their derivatives, float64) most of the cold compile is the vectoriser's code
#: generation: 83-89 s instead of 188-206 s, and the batch-20 step no slower (docs/perf_notes.md).
#: Not ``FastAgent``'s default: the MLP agent's batch-1 step was benchmarked with it only once, on
#: a loaded machine (equal step times within noise, compile 2.6-4.5x shorter; docs/perf_notes.md).
#: The experiments' compiled agent (``agent_backend=inductor|auto``, experiments/build.py) uses it.
SCALAR_LOOP_OPTIONS = {"cpp.vec_isa_ok": False}

_aten = torch.ops.aten
_STRUCTURE_EPOCH = [0]      # bumped whenever any nn.Module registers a parameter/buffer/submodule
_HOOKS_INSTALLED = [False]


def _bump_epoch(*_args):
    _STRUCTURE_EPOCH[0] += 1


def _install_structure_hooks() -> None:
    """Global module registration hooks (once per process): they only bump a counter."""
    if _HOOKS_INSTALLED[0]:
        return
    from torch.nn.modules import module as _m
    _m.register_module_parameter_registration_hook(_bump_epoch)
    _m.register_module_buffer_registration_hook(_bump_epoch)
    _m.register_module_module_registration_hook(_bump_epoch)
    _HOOKS_INSTALLED[0] = True


def small_gemm_decompositions(max_rows: int = SMALL_GEMM_ROWS) -> dict:
    """``make_fx`` decompositions of ``mm / addmm / bmm`` into ``(a[..., :, None] * b[..., None, :, :]).sum(-2)``.

    Applied only to products whose left factor has at most ``max_rows`` rows (``a (..., M, K)``,
    ``M <= max_rows``); larger ones stay BLAS calls (returning ``NotImplemented`` keeps the op).
    At batch 1 every product of the agent step is ``(1..2) x 64 @ 64 x 64``: as loops, Inductor
    fuses them with the surrounding element-wise work into one C++ kernel.
    """
    def mm(a, b):
        if a.shape[-2] > max_rows:
            return NotImplemented
        return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)

    def addmm(c, a, b, *, beta=1, alpha=1):
        if a.shape[-2] > max_rows:
            return NotImplemented
        return beta * c + alpha * (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)

    return {_aten.mm.default: mm, _aten.bmm.default: mm, _aten.addmm.default: addmm}


@functools.cache
def _stack_wrapper_class():
    """Inductor's CPU C++ wrapper that stack-allocates intermediates, but never graph outputs.

    ``CppWrapperCpuArrayRef`` (torch 2.13) also puts graph *outputs* on the stack and returns
    them through a ``thread_local`` cached tensor: every call then returns tensors that share
    storage with the previous call's outputs. The agent feeds each step's output belief back as
    the next step's input, so that aliasing gives wrong numbers (float64 batch (3,): actions off
    by up to 4 N m in tests/inference/test_fast.py) and would also overwrite any belief a caller
    kept. This subclass heap-allocates every buffer that is (or underlies) a graph output.
    """
    from torch._inductor.codegen.cpp_wrapper_cpu_array_ref import CppWrapperCpuArrayRef
    from torch._inductor.virtualized import V

    class StackIntermediatesCppWrapper(CppWrapperCpuArrayRef):
        def can_stack_allocate_buffer(self, buffer):
            return (buffer.get_name() not in V.graph.get_output_names()
                    and super().can_stack_allocate_buffer(buffer))

        @staticmethod
        def create(is_subgraph, subgraph_name, parent_wrapper, partition_signatures=None):
            return StackIntermediatesCppWrapper()

    return StackIntermediatesCppWrapper


#: our compiles patch a process-wide Inductor registration: one at a time
_COMPILE_LOCK = threading.Lock()


@contextlib.contextmanager
def _cpu_cpp_wrapper_matching(options: dict):
    """Make Inductor's CPU C++ wrapper class follow ``options`` for one compile (torch 2.13).

    Two work-arounds, both confined to this compile. (1) Inductor picks the CPU C++ wrapper
    class once per process, from the configuration at its first compile of any graph; a later
    ``aot_inductor.allow_stack_allocation`` option is then silently ignored (heap buffers), and
    FX-graph-cache entries written under the option hold that code. (2) With the option, the
    stock class stack-allocates graph outputs too and returns aliased tensors
    (:func:`_stack_wrapper_class`). So this registers :func:`_stack_wrapper_class` when the
    option is on, the plain ``CppWrapperCpu`` when it is off, and restores the process's
    registration afterwards. Where Inductor's internals differ (another torch version) the
    compile runs as it is; :func:`_fresh_outputs` still guards against aliased outputs.
    """
    try:
        from torch._inductor.codegen import common
        from torch._inductor.codegen.cpp_wrapper_cpu import CppWrapperCpu
        common.init_backend_registration()
        old = common.device_codegens.get("cpu")
        want = _stack_wrapper_class() if options.get(_STACK_OPTION) else CppWrapperCpu
    except Exception:  # noqa: BLE001 -- another torch: compile as it is (_fresh_outputs guards)
        old = want = None
    if old is None or old.cpp_wrapper_codegen is want:
        yield
        return
    patched = copy.copy(old)
    patched.cpp_wrapper_codegen = want
    common.device_codegens["cpu"] = patched
    try:
        yield
    finally:
        common.device_codegens["cpu"] = old


_PRIMITIVES = (int, float, bool, str)


def _module_structure(model):
    """``(signature, names, tensors)`` of a model: what the traced graph is specialized on.

    ``names``/``tensors``: all parameters and buffers (``functional_call`` names), the graph
    inputs. ``signature``: their names, shapes, dtypes, devices, and each submodule's type,
    ``training`` flag and plain attributes. A non-module callable is a constant of the graph
    (keyed by identity).
    """
    if not isinstance(model, nn.Module):
        return (id(model),), (), ()
    named = list(model.named_parameters()) + list(model.named_buffers())
    names = tuple(n for n, _ in named)
    tensors = tuple(t for _, t in named)
    subs = tuple((type(sub), sub.training,
                  tuple((k, v) for k, v in vars(sub).items() if type(v) in _PRIMITIVES))
                 for sub in model.modules())
    sig = (id(model), subs, tuple((n, tuple(t.shape), t.dtype, t.device) for n, t in named))
    return sig, names, tensors


def _layout_all(state) -> tuple:
    """Layouts (shape, strides, dtype, device) of the belief state tensors."""
    return tuple(_layout(x) for x in state)


def _frozen(x):
    """Hashable copy of a configuration value (lists -> tuples)."""
    if isinstance(x, (list, tuple)):
        return tuple(_frozen(v) for v in x)
    return x


def _fresh_outputs(call, example: list) -> bool:
    """True if two calls return tensors that share memory neither with the inputs nor each other.

    The agent feeds each step's outputs back as the next step's inputs and callers keep them (a
    belief history), so every output must be a new tensor. The first call's outputs stay alive
    while the second runs, so the allocator cannot hand their memory out again.
    """
    first = call(example)
    second = call(example)     # (``first`` is still alive here)
    inputs = {t.untyped_storage().data_ptr() for t in example}
    a = {t.untyped_storage().data_ptr() for t in first}
    b = {t.untyped_storage().data_ptr() for t in second}
    return not (a & inputs or b & inputs or a & b)


def _inductor_entry_points(gm, example: list, options: dict):
    """``(compile_fx, compile_fx_inner, functorch_config_patch)`` of torch 2.13's Inductor, checked
    to accept the call :meth:`TracedStep._compile` makes; raises ImportError / AttributeError /
    TypeError where another torch differs."""
    from torch._inductor.compile_fx import compile_fx, compile_fx_inner
    patch = torch._functorch.config.patch
    inspect.signature(compile_fx).bind(gm, example, inner_compile=compile_fx_inner, config_patches=options)
    return compile_fx, compile_fx_inner, patch


def _public_compile(gm, example: list, reason: BaseException):
    """The traced step compiled by the public ``torch.compile`` (Inductor backend, its default
    options): the fallback of :meth:`TracedStep._compile` when Inductor's internals differ.

    Returns ``(fn, None)``. Dynamo guards every call (~tens of us more per step at batch 1) and
    the options of :data:`TRACED_INDUCTOR_OPTIONS` are not applied (they are internal settings).
    """
    warnings.warn(f"FastAgent: torch {torch.__version__}'s Inductor internals differ from the tested "
                  f"2.13 ({type(reason).__name__}: {str(reason).splitlines()[0][:200] if str(reason) else ''}); "
                  f"compiling the traced step with the public torch.compile instead (same numbers, "
                  f"slower calls)", RuntimeWarning, stacklevel=4)
    fn = torch.compile(gm, backend="inductor", fullgraph=True, dynamic=False)
    with torch.no_grad():
        fn(*example)      # compile now, not at the first step
    return fn, None


class _Method(nn.Module):
    """``forward`` = ``model.<name>``: lets ``torch.func.functional_call`` run another method of a
    model with substituted tensors (``model``'s names with the prefix ``model.``)."""

    def __init__(self, model: nn.Module, name: str):
        super().__init__()
        self.model, self.name = model, name

    def forward(self, *args):
        return getattr(self.model, self.name)(*args)


class _Bound:
    """``model`` called with the graph's tensors ``params`` (``functional_call``); a model's known
    action Jacobian (``value_and_action_jacobian``, see
    :func:`~torch_aif.inference.free_energy.h_and_action_jacobian`) is bound the same way, so the
    traced step takes the route the eager step takes."""

    def __init__(self, model: nn.Module, params: dict):
        self.model, self.params = model, params
        if hasattr(model, "value_and_action_jacobian"):
            method = _Method(model, "value_and_action_jacobian")
            prefixed = {"model." + k: v for k, v in params.items()}
            self.value_and_action_jacobian = lambda x: torch.func.functional_call(method, prefixed, (x,))

    def __call__(self, *args):
        return torch.func.functional_call(self.model, self.params, args)


class TracedStep:
    """The agent step for one static key: ``make_fx`` to ATen, then ``torch._inductor.compile``.

    ``inputs`` (a flat tuple of tensors, in this order): every model tensor of ``g_v``, ``h`` and
    the precisions (``_module_structure`` order); ``mu, mu1, mu2, a, diverged``; the present
    observation fields of ``q, qd, v, vd, visible``; the applied action (if given); the goal
    tensors (``goal.tensors()``: targets, an image goal's rest posture); the torque limit (if any). Outputs: ``(AgentState, E (..., 1 + n_terms))`` with
    ``E[..., 0] = F`` and ``E[..., 1 + i]`` the term ``term_names[i]``.
    """

    def __init__(self, agent, structures, present: tuple, has_applied: bool, has_limit: bool,
                 inputs: tuple, small_gemm_rows: int, options: Optional[dict]):
        g_v, h, prec_mod = agent.g_v, agent.h, agent.precisions
        goals, cfg = tuple(agent.goals), agent.config
        sizes = [len(s[1]) for s in structures]
        self.term_names: list = []

        def bind(model, names, tensors):
            if not isinstance(model, nn.Module):
                return model
            params = dict(zip(names, tensors))
            return _Bound(model, params)

        def flat(*xs):
            xs = list(xs)
            models = []
            for (_, names, _), k in zip(structures, sizes):
                models.append((names, xs[:k]))
                xs = xs[k:]
            state = AgentState(*xs[:5])
            xs = xs[5:]
            obs = dict(zip(present, xs[:len(present)]))
            xs = xs[len(present):]
            applied = xs.pop(0) if has_applied else None
            gls = []
            for g in goals:
                gls.append(g.with_tensors([xs.pop(0) for _ in g.tensors()]))
            limit = xs.pop(0) if has_limit else None
            new, F, terms = fast_step(state, *(obs.get(k) for k in _FIELDS), applied,
                                      bind(prec_mod, *models[2]), bind(g_v, *models[0]),
                                      bind(h, *models[1]), tuple(gls), cfg, limit)
            self.term_names[:] = list(terms)
            # F and its terms as one (..., 1 + n_terms) output: fewer tensors cross the call
            return (*new, torch.stack([F, *terms.values()], dim=-1))

        # traced and compiled on copies: inputs that happen to be one tensor (or views of one)
        # in this first call must not become one graph input (the fake-tensor memo of make_fx
        # and AOT autograd's deduplication would both fold them for good)
        example = [t.clone() for t in inputs]
        decomp = (small_gemm_decompositions(small_gemm_rows)
                  if inputs[sum(sizes)].device.type == "cpu" and small_gemm_rows > 0 else {})
        try:
            # tensors a model holds outside its parameters/buffers (e.g. the constants of a
            # pytorch-kinematics chain) are baked into the graph as constants
            gm = make_fx(flat, tracing_mode="fake", decomposition_table=decomp,
                         _allow_non_fake_inputs=True)(*example)
        except Exception as e:  # noqa: BLE001 -- re-raised with the cause and the way out
            msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
            raise RuntimeError(
                f"FastAgent(backend='inductor') could not trace the agent step with fake tensors "
                f"({type(e).__name__}: {msg[:300]}). A model probably branches in Python on "
                f"tensor values (e.g. int(buffer)); use FastAgent(..., backend='dynamo') for "
                f"such models.") from e
        self.graph = gm
        options = dict(options or {})
        if options.get(_STACK_OPTION):
            # a reused buffer keeps its (stack) storage, so an output could reuse a stack
            # intermediate; with stack allocation there is nothing to save by reuse anyway
            options["allow_buffer_reuse"] = options["inplace_buffers"] = False
        self.fn, self.raw = self._compile(gm, example, options)
        self.stack_allocation = bool(options.get(_STACK_OPTION))
        fresh = _fresh_outputs(self._call, example)
        if not fresh and self.stack_allocation:
            # safety net: Inductor's stack-allocating wrapper aliased an output; heap buffers
            self.fn, self.raw = self._compile(gm, example, {**options, _STACK_OPTION: False})
            self.stack_allocation = False
            fresh = _fresh_outputs(self._call, example)
        if not fresh:
            raise RuntimeError("FastAgent: the compiled step returns tensors that share memory "
                               "with its inputs or its previous outputs")

    @staticmethod
    def _compile(gm, example: list, options: dict):
        """``(wrapped, raw)``: Inductor's compile of ``gm`` and its unwrapped callable (or ``None``).

        Uses Inductor's own entry points (``torch._inductor.compile_fx``, torch 2.13). Where they
        are missing or have another signature (another torch), falls back to the public
        :func:`_public_compile` with a warning: same graph, same numbers, slower calls.
        """
        try:
            compile_fx, compile_fx_inner, patch = _inductor_entry_points(gm, example, options)
        except (ImportError, AttributeError, TypeError) as e:
            return _public_compile(gm, example, e)
        compiled = []

        def inner_compile(graph, example_inputs, **kwargs):
            out = compile_fx_inner(graph, example_inputs, **kwargs)
            compiled.append(out)
            return out

        # AOT autograd's own cache would skip inner_compile (Inductor's FX graph cache still
        # serves the compiled code)
        with _COMPILE_LOCK, torch.no_grad(), _cpu_cpp_wrapper_matching(options), \
                patch(enable_autograd_cache=False), warnings.catch_warnings():
            # Inductor's own lowering calls a torch helper it has deprecated (torch 2.13): not ours
            # to fix, and not the user's
            warnings.filterwarnings("ignore", message=r".*torch\._prims_common\.check.*",
                                    category=FutureWarning)
            fn = compile_fx(gm, example, inner_compile=inner_compile, config_patches=options)
        return fn, TracedStep._raw_callable(fn, compiled, example)

    @staticmethod
    def _raw_callable(fn, compiled: list, example: list):
        """Inductor's own compiled function of the graph, or ``None`` (then ``fn`` is used).

        ``fn`` wraps it in AOT autograd's runtime wrappers (grad mode, lifted graph constants,
        input mutation and output aliasing epilogues: ~4-6 us per call at batch 1). They can be
        skipped only when they pass our inputs through untouched and return the compiled
        function's outputs as they are; that is checked by watching one wrapped call on the
        example (a graph with lifted constants, for instance, gets extra leading arguments and
        keeps the wrapped call).
        """
        if len(compiled) != 1 or not callable(getattr(compiled[0], "current_callable", None)):
            return None
        graph, raw = compiled[0], compiled[0].current_callable
        seen = []

        def watch(args):
            seen.append(list(args))     # copied: the boxed callee clears its argument list
            out = raw(args)
            seen.append(out)
            return out

        graph.current_callable = watch
        try:
            with torch.no_grad():
                ref = fn(*example)
        finally:
            graph.current_callable = raw
        if len(seen) != 2:
            return None
        args, out = seen
        passes_inputs = len(args) == len(example) and all(a is e for a, e in zip(args, example))
        passes_outputs = (isinstance(out, (list, tuple)) and len(out) == len(ref)
                          and all(o is r for o, r in zip(out, ref)))
        return raw if passes_inputs and passes_outputs else None

    def _call(self, inputs) -> list:
        if self.raw is not None:
            return self.raw(list(inputs))
        with torch.no_grad():
            return self.fn(*inputs)

    def __call__(self, inputs: tuple):
        out = self._call(inputs)
        return AgentState(*out[:5]), out[5]


class FastAgent(ActiveInferenceAgent):
    """:class:`ActiveInferenceAgent` whose ``step`` runs a compiled :func:`fast_step`.

    Same constructor arguments (plus the compile settings), same ``reset`` / ``set_goal`` /
    ``belief`` / ``free_energy`` / ``diverged``, same numbers. The first step for a new static key
    (batch shape, dtype, configuration, ...) traces and compiles (~5-15 s on 2 CPU cores with
    ``backend="inductor"``, 20-100 s with ``"dynamo"``); later steps run the compiled graph.
    Build one from an existing agent with :func:`compile_agent`.

    Args:
        backend: ``"inductor"`` (default; trace + Inductor, no Dynamo at call time, keyed by the
            agent, see the module docstring) or ``"dynamo"`` (``torch.compile``, guarded).
        small_gemm_rows: (inductor, CPU) products with at most this many rows are decomposed
            into fused loops (:func:`small_gemm_decompositions`); 0 keeps every BLAS call.
        options: Inductor options (inductor backend: default none; dynamo backend: default
            :data:`DEFAULT_INDUCTOR_OPTIONS`).
        mode, dynamic: ``torch.compile`` settings (dynamo backend only).
        skip_guards: (dynamo backend, opt-in) after one fully guarded call, later calls with an
            unchanged static key run under ``torch.compiler.set_stance(skip_guard_eval_unsafe=True)``.
            The key is the inductor backend's key plus the values of the models' 0-dim buffers
            (one host sync each: meant for CPU).
    """

    _PLAIN_ATTRS = ActiveInferenceAgent._PLAIN_ATTRS | {
        "_validated", "_last_key", "_last_entry", "_guarded_key", "_structures", "_last_out",
        "_last_state_layout", "_last_energies", "_config_cache", "_convert"}

    def __init__(self, g_v: nn.Module, h: nn.Module, config: Optional[AgentConfig] = None,
                 precisions: Optional[Precisions] = None, *, backend: str = "inductor",
                 small_gemm_rows: int = SMALL_GEMM_ROWS, mode: Optional[str] = None,
                 dynamic: bool = False, options: Optional[dict] = None,
                 skip_guards: bool = False):
        super().__init__(g_v=g_v, h=h, config=config, precisions=precisions)
        if backend not in BACKENDS:
            raise ValueError(f"FastAgent: backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "inductor" and (mode not in (None, "default") or dynamic or skip_guards):
            raise ValueError("FastAgent: mode, dynamic and skip_guards apply to backend='dynamo' only")
        if int(small_gemm_rows) < 0:
            raise ValueError(f"FastAgent: small_gemm_rows must be >= 0, got {small_gemm_rows}")
        self.backend = backend
        self.small_gemm_rows = int(small_gemm_rows)
        self._options = options
        self._validated = None  # layout of the last observation that passed the eager checks
        if backend == "dynamo":
            self._compiled = compile_step(mode=mode, dynamic=dynamic, options=options)
        else:
            _install_structure_hooks()
        self.skip_guards = bool(skip_guards)
        self._guarded_key = None  # static key of the last call made with full guards (dynamo)
        self._graphs: dict = {}   # static key -> TracedStep (inductor)
        self._structures = None   # (epoch, structures of g_v, h, precisions)
        self._last_key = self._last_entry = None   # key and graph of the last traced step
        self._last_out = self._last_state_layout = None   # last output state and its layout
        self._last_energies = None                 # (E (..., 1 + n_terms), term names)
        self._config_cache = None    # (what the config key was built from, the key)
        self._convert = ()           # per present field: needs .to(mu) (set on validation)

    # ------------------------------------------------------------------ keys
    def _config_key(self) -> tuple:
        """The non-model, non-layout part of the static key (see the module docstring).

        Rebuilt only when a config or goal attribute was assigned anywhere
        (:data:`~torch_aif.inference.epoch.SETTINGS_EPOCH`), or the config, goals, torque limit,
        enabled precisions or thread count of this agent were replaced or changed.
        """
        enabled = tuple(self._modules["precisions"].enabled.values())
        threads = torch.get_num_threads()
        c = self._config_cache
        if (c is not None and c[0] == SETTINGS_EPOCH[0] and c[1] is self.config
                and c[2] is self.goals and c[3] is self._limit and c[4] == enabled
                and c[5] == threads):
            return c[6]
        goals = tuple((type(g), tuple(v for v in vars(g).values() if not isinstance(v, Tensor)),
                       tuple(_layout(t) for t in g.tensors())) for g in self.goals)
        key = (threads, tuple(vars(self.config).values()), goals, enabled, _layout(self._limit))
        self._config_cache = (SETTINGS_EPOCH[0], self.config, self.goals, self._limit, enabled,
                              threads, key)
        return key

    def _model_structures(self):
        """Structures of ``g_v``, ``h``, precisions; re-read only after a module registration."""
        epoch = _STRUCTURE_EPOCH[0]
        if self._structures is None or self._structures[0] != epoch:
            structures = tuple(_module_structure(m) for m in (self.g_v, self.h, self.precisions))
            self._structures = (epoch, structures, tuple(t for s in structures for t in s[2]),
                                tuple(s[0] for s in structures))
        return self._structures

    def _static_key(self, layout) -> tuple:
        """Dynamo backend's skip-guards key: layout, config key, model structures, 0-dim buffer values."""
        models = tuple((s[0], tuple(t.item() for t in s[2] if t.dim() == 0))
                       for s in (_module_structure(m) for m in (self.g_v, self.h)))
        return (layout, self._config_key(), id(self.precisions), models)

    def retrace(self) -> None:
        """Forget every compiled graph (inductor backend): the next step traces and compiles anew.

        Needed only after changing a plain Python attribute of a model in place (see the module
        docstring); everything else is detected.
        """
        self._graphs.clear()
        self._structures = None
        self._last_key = self._last_entry = None
        self._last_out = self._last_state_layout = None
        self._config_cache = None

    # ------------------------------------------------------------------ step
    def reset(self, *args, **kwargs) -> None:
        super().reset(*args, **kwargs)
        self._last_energies = None

    @property
    def free_energy(self) -> dict:
        """Last step's free energy: ``{"total": F (...), <term name>: (...), ...}``."""
        if self._last_energies is not None:
            E, names = self._last_energies
            return {"total": E[..., 0], **{n: E[..., i + 1] for i, n in enumerate(names)}}
        return super().free_energy

    def step(self, observation, applied_action: Optional[Tensor] = None) -> Tensor:
        """Perceive ``observation`` and return the next action ``a (..., n)`` (see the base class)."""
        state = self._require_state()
        mu = state.mu
        if observation is None:
            raise TypeError("observation is None")
        if isinstance(observation, Mapping):
            fields = [observation.get(k) for k in _FIELDS]
        else:
            fields = [getattr(observation, k, None) for k in _FIELDS]
        if fields[4] is not None and not torch.is_tensor(fields[4]):
            fields[4] = torch.as_tensor(fields[4], device=mu.device)
        layout = (tuple(map(_layout, fields)), _layout(applied_action), mu.shape, mu.dtype,
                  mu.device)
        if layout != self._validated:
            # the library's own checks, eagerly (raise ValueError/TypeError naming the field)
            as_sensor_sample(observation, mu.shape[-1], mu.shape[:-1], mu, check=True)
            if applied_action is not None:
                self._check_applied_action(applied_action, mu)
            self._validated = layout
            # which present fields need a cast to the belief's dtype/device (visible stays bool)
            self._convert = tuple(k != "visible" and (x.dtype != mu.dtype or x.device != mu.device)
                                  for k, x in zip(_FIELDS, fields) if x is not None)
        if applied_action is not None:
            applied_action = applied_action.to(mu)
        if self.backend == "inductor":
            new, E, names = self._step_traced(state, fields, applied_action, layout)
            out = self._commit(new, None, {})
            self._last_energies = (E, names)
            return out
        with torch.no_grad():
            new, F, terms = self._step_dynamo(state, fields, applied_action, layout)
        self._last_energies = None
        return self._commit(new, F, terms)

    def _step_traced(self, state, fields, applied, layout):
        """One step through the traced graph of this static key (traced and compiled on a miss)."""
        _, structures, model_tensors, model_sigs = self._model_structures()
        mu = state.mu
        obs = [x for x in fields if x is not None]
        if any(self._convert):
            obs = [x.to(mu) if c else x for x, c in zip(obs, self._convert)]
        inputs = (*model_tensors, *state, *obs,
                  *(() if applied is None else (applied,)),
                  *[t for g in self.goals for t in g.tensors()],
                  *(() if self._limit is None else (self._limit,)))
        # the belief state is normally the last graph's own output (known layout)
        state_layout = self._last_state_layout if state is self._last_out else _layout_all(state)
        key = (layout, self._config_key(), model_sigs, state_layout)
        entry = self._last_entry
        if key != self._last_key:
            frozen = _frozen(key)
            entry = self._graphs.get(frozen)
            if entry is None:
                present = tuple(k for k, x in zip(_FIELDS, fields) if x is not None)
                entry = TracedStep(self, structures, present, applied is not None,
                                   self._limit is not None, inputs, self.small_gemm_rows,
                                   self._inductor_options(mu))
                self._graphs[frozen] = entry
            self._last_key, self._last_entry = key, entry
        new, E = entry(inputs)
        self._last_out, self._last_state_layout = new, state_layout
        return new, E, entry.term_names

    def _inductor_options(self, mu: Tensor) -> dict:
        """Inductor options for a new graph: :data:`TRACED_INDUCTOR_OPTIONS`, then the agent's.

        Stack allocation is asked for only on CPU and at small batch (at most
        ``small_gemm_rows`` arms, where the whole step is one fused kernel with ~1 KB buffers);
        at large batch the buffers are large, Inductor would not put them on the stack anyway,
        and the heap path keeps Inductor's buffer reuse. An explicit option of the agent wins.
        """
        opts = dict(TRACED_INDUCTOR_OPTIONS)
        if mu.device.type != "cpu" or mu[..., 0].numel() > max(self.small_gemm_rows, 1):
            opts[_STACK_OPTION] = False
        opts.update(self._options or {})
        return opts

    def _step_dynamo(self, state, fields, applied, layout):
        q, qd, v, vd, visible = fields
        args = (state, q, qd, v, vd, visible, applied, self.precisions, self.g_v, self.h,
                self.goals, self.config, self._limit)
        if self.skip_guards:
            key = self._static_key(layout)
            if key == self._guarded_key:
                with torch.compiler.set_stance("default", skip_guard_eval_unsafe=True):
                    return self._compiled(*args)
            out = self._compiled(*args)   # first call with this key: full guards
            self._guarded_key = key
            return out
        return self._compiled(*args)


def compile_agent(agent: ActiveInferenceAgent, backend: str = "inductor",
                  small_gemm_rows: int = SMALL_GEMM_ROWS, mode: Optional[str] = None,
                  dynamic: bool = False, options: Optional[dict] = None,
                  skip_guards: bool = False) -> FastAgent:
    """A :class:`FastAgent` sharing ``agent``'s models, precisions, config, goals and state.

    The models are shared, not copied: a learner that keeps training ``g_v``/``h`` in place is
    seen by the compiled step (parameters are graph inputs, so updating their values does not
    recompile). Settings as in :class:`FastAgent`.
    """
    if not isinstance(agent, ActiveInferenceAgent):
        raise TypeError(f"compile_agent expects an ActiveInferenceAgent, got {type(agent).__name__}")
    fast = FastAgent(agent.g_v, agent.h, agent.config, agent.precisions, backend=backend,
                     small_gemm_rows=small_gemm_rows, mode=mode, dynamic=dynamic,
                     options=options, skip_guards=skip_guards)
    fast.state = agent.state
    fast.goals = agent.goals
    fast._limit = agent._limit
    return fast
