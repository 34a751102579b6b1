"""The small SPD solve of the agent (torch_aif.inference.linalg.spd_solve) against LAPACK."""
import pytest
import torch

from torch_aif.inference.fast import small_gemm_decompositions
from torch_aif.inference.linalg import UNROLL_MAX, spd_solve


def _spd(n, batch, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    J = torch.randn(*batch, n, n, generator=g, dtype=torch.float64)
    return (J.mT @ J + 0.1 * torch.eye(n, dtype=torch.float64)).to(dtype), \
        torch.randn(*batch, n, generator=g, dtype=torch.float64).to(dtype)


@pytest.mark.parametrize("n", [1, 2, 3, UNROLL_MAX, UNROLL_MAX + 2])
def test_spd_solve_equals_lapack(n):
    A, b = _spd(n, (4, 3), seed=n)
    x = spd_solve(A, b)
    assert x.shape == (4, 3, n)
    torch.testing.assert_close(x, torch.linalg.solve(A, b.unsqueeze(-1)).squeeze(-1),
                               rtol=1e-10, atol=1e-10)


def test_spd_solve_float32_and_unbatched():
    A, b = _spd(2, (), seed=0, dtype=torch.float32)
    torch.testing.assert_close(spd_solve(A, b), torch.linalg.solve(A, b), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("n", [2, UNROLL_MAX + 1])
def test_spd_solve_gradients_match_finite_differences(n):
    A, b = _spd(n, (2,), seed=10 + n)
    # symmetric parametrization: the solve reads only the lower triangle
    L = A.tril().requires_grad_()
    b = b.requires_grad_()
    f = lambda L_, b_: spd_solve(L_ + L_.tril(-1).mT, b_)  # noqa: E731
    assert torch.autograd.gradcheck(f, (L, b))


def test_non_positive_definite_gives_nan_not_an_exception():
    A = torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=torch.float64)   # eigenvalues 3, -1
    x = spd_solve(A, torch.ones(2, dtype=torch.float64))
    assert not torch.isfinite(x).all()
    with pytest.raises(ValueError, match="spd_solve"):
        spd_solve(torch.eye(2), torch.ones(3))


def test_small_gemm_decomposition_replaces_only_small_products():
    from torch.fx.experimental.proxy_tensor import make_fx
    dec = small_gemm_decompositions(max_rows=4)
    W = torch.randn(8, 5, dtype=torch.float64)
    bias = torch.randn(5, dtype=torch.float64)
    f = lambda x: torch.addmm(bias, x, W) + x @ W  # noqa: E731
    for rows, expect_mm in ((3, False), (9, True)):
        x = torch.randn(rows, 8, dtype=torch.float64)
        gm = make_fx(f, decomposition_table=dec)(x)
        targets = {str(n.target) for n in gm.graph.nodes if n.op == "call_function"}
        assert any("mm" in t for t in targets) == expect_mm, targets
        torch.testing.assert_close(gm(x), f(x), rtol=1e-12, atol=1e-12)
