"""Helpers for testing code built on the GP layer: random GPs and a naive reference posterior.

The reference posterior uses GPyTorch's kernel matrix and a dense ``torch.linalg.solve``,
independent of the cached factors and closed forms under test. Nothing here is imported by the
library itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from torchgpvi.gp.exact import GaussianProcess

__all__ = ["naive_posterior", "random_gp"]


def naive_posterior(gp: GaussianProcess, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior mean and latent variance at ``q x d`` queries, ``q x k`` each, by dense algebra."""
    X, Y = gp.inputs, gp.targets.transpose(0, 1)  # n x d, k x n
    k = gp.num_outputs
    with torch.no_grad():
        kern = gp.kernel
        Kxx = kern(X.expand(k, *X.shape), X.expand(k, *X.shape)).to_dense()
        noise = gp.likelihood.noise.reshape(k, 1, 1)
        A = Kxx + noise * torch.eye(X.shape[0], dtype=X.dtype, device=X.device)
        Ks = kern(x.expand(k, *x.shape), X.expand(k, *X.shape)).to_dense()  # k x q x n
        kss = kern(x.expand(k, *x.shape), x.expand(k, *x.shape), diag=True)  # k x q
        sol = torch.linalg.solve(A, Ks.transpose(-1, -2))  # k x n x q
        mean = (Ks @ torch.linalg.solve(A, Y.unsqueeze(-1))).squeeze(-1)
        var = kss - (Ks.transpose(-1, -2) * sol).sum(-2)
    return mean.T, var.T


def random_gp(
    gen: torch.Generator,
    d: int,
    k: int,
    n: int,
    periodic: Sequence[int] = (),
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> GaussianProcess:
    """A GP on ``n`` random points in ``[-2, 2]^d`` (angles in ``[-pi, pi)``) with random
    targets ``n x k`` and random hyperparameters (drawn on the CPU from ``gen``)."""
    X = torch.rand(n, d, generator=gen, dtype=dtype) * 4 - 2
    if periodic:
        X[:, list(periodic)] = (
            torch.rand(n, len(periodic), generator=gen, dtype=dtype) * 2 * math.pi - math.pi
        )
    Y = torch.randn(n, k, generator=gen, dtype=dtype)
    gp = GaussianProcess(X.to(device), Y.to(device), periodic=periodic)
    ell = 0.3 + 1.5 * torch.rand(k, d, generator=gen, dtype=dtype)
    for p in periodic:
        ell[:, p] = ell[:, p].clamp_max(1.5)
    gp.set_hyperparameters(
        lengthscale=ell.to(device),
        outputscale=(0.2 + 2 * torch.rand(k, generator=gen, dtype=dtype)).to(device),
        noise=(1e-3 + 0.1 * torch.rand(k, generator=gen, dtype=dtype)).to(device),
    )
    return gp
