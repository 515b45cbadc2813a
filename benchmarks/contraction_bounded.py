#!/usr/bin/env python
"""A probe for issue 29 ("Adapts as the title says"), item 1: the GP read-out with bounded rows.

    python benchmarks/contraction_bounded.py --variants gp zero ybar low \
        --out docs/data/contraction_bounded_probe.json
    python benchmarks/contraction_bounded.py --variants simplex positive \
        --out docs/data/contraction_simplex_probe.json
    python benchmarks/contraction_bounded.py --variants simplex --value-points 600 \
        --value-budget 700 --out docs/data/contraction_simplex_dense_probe.json
    python benchmarks/contraction_bounded.py --variants barycentric \
        --out docs/data/contraction_barycentric_probe.json
    python benchmarks/contraction_bounded.py --variants simplex-act simplex-sweep \
        --out docs/data/contraction_split_probe.json

The GP read-out's backup is ``y -> max_a [I_R + gamma B_a y]``, where row ``b`` of ``B_a`` is
``K^-1 w`` and ``w = E[k(s', X)]`` (eq. 8). It is a sup-norm contraction when every row has
``||b||_1 <= 1``. The candidate measured here, which is **not** in the library, bounds each row:

    E[V(s')] = m0 + lambda (b^T y - m0 b^T 1),      lambda = min(1, 1 / ||b||_1),

so the backup is a ``gamma``-contraction by construction whatever ``m0`` (a constant).
``m0`` is GP^v's prior mean 0 (``zero``); the targets' mean at the sweep (``ybar``); or their
minimum (``low``, pessimistic). ``ybar`` and ``low`` depend on ``y``, so for them the bound is
per sweep only.

The GP's rows sum to 1 but have ``||b||_1`` near 3 (the ``gp`` runs' row figures). The bound
therefore shrinks them about threefold, which shortens the horizon. Two candidates keep the mass
and drop the negative lobes instead. ``simplex`` projects each row onto the probability simplex;
``positive`` keeps the positive part and renormalises. Both give stochastic rows, so the backup
is a ``gamma``-contraction (rho = ``gamma``) whatever the data.

Stochastic rows lose what the GP's negative lobes give: a read-out that follows the next state
between support points. When one step moves the state by less than the points' spacing, the
weights then fall on the state's own neighbourhood, and the backup sees no progress.
``barycentric`` therefore projects each row onto the stochastic rows whose mean is the next
state's mean (:func:`barycentric_rows`). Such rows reproduce every linear function of the state,
like the barycentric interpolators of Munos & Moore, and the backup is still a
``gamma``-contraction.

``simplex-act`` and ``simplex-sweep`` use the simplex read-out in one place only: in ``act``
(the greedy actions, the evaluation included) with GP sweeps, or in the sweeps with the GP's
``act``. They say which of the two the GP's negative lobes are needed for.

Each candidate is installed by replacing
:meth:`~torchgpvi.value_iteration.QFunction.expected_value` and ``policy_operator`` in this
process: ``act``, the sweeps and ``backup_spectral_radius()`` all use it.

For each variant and seed, the deterministic pendulum preset learns ``--episodes`` episodes.
After each episode the script records rho, the guard's clipped sweeps and the evaluation error,
with the optimum about 112. For the GP read-out as it is (``gp``), it also records the rows of
the greedy backup: the median ``||b||_1`` and the median ``b^T 1``. These say why bounding them
costs the long horizon that ``gamma = 0.995`` needs.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

VARIANTS = (
    "gp", "zero", "ybar", "low", "simplex", "positive", "barycentric", "simplex-act",
    "simplex-sweep",
)  # fmt: skip
SPLIT = {"simplex-act": True, "simplex-sweep": False}  # the simplex read-out only in act / not
IN_ACT = [False]  # whether the agent's act (or predict) is running
STOCHASTIC = ("simplex", "positive", "barycentric")


def simplex_rows(B: torch.Tensor) -> torch.Tensor:
    """Each row of ``B`` (``q x n``) projected onto the probability simplex (the Euclidean
    nearest ``p >= 0`` with ``sum p = 1``; Duchi et al. 2008, by sorting)."""
    n = B.shape[1]
    U, _ = torch.sort(B, dim=1, descending=True)
    css = U.cumsum(1) - 1
    k = torch.arange(1, n + 1, dtype=B.dtype, device=B.device)
    r = ((U - css / k) > 0).sum(1, keepdim=True)
    return torch.clamp(B - css.gather(1, r - 1) / r, min=0)


def barycentric_rows(
    B: torch.Tensor, D: torch.Tensor, iters: int = 40
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each row ``b`` of ``B`` (``q x n``) projected onto ``{p >= 0, sum p = 1, sum_j p_j D_j =
    0}``, with ``D`` (``q x n x d``) the offsets ``x_j - mu`` of the support points from the
    row's next-state mean. The weights reproduce every linear function of the state, as
    barycentric interpolation does (Munos & Moore), and they stay stochastic. The solver is a
    semi-smooth Newton method on the ``1 + d`` multipliers, started from the simplex
    projection. Rows where it does not converge (``mu`` outside the hull of the points) keep the
    simplex projection. Returns ``(P, converged)``."""
    q, n, d = D.shape
    A = torch.cat([D.new_ones(q, n, 1), D], dim=2)  # q x n x (1 + d)
    c = D.new_zeros(q, 1 + d)
    c[:, 0] = 1.0
    P0 = simplex_rows(B)
    on = P0 > 0
    lam = D.new_zeros(q, 1 + d)
    lam[:, 0] = -((B - P0) * on).sum(1) / on.sum(1)
    ridge = 1e-12 * torch.eye(1 + d, dtype=B.dtype, device=B.device)
    for _ in range(iters):
        z = B + (A @ lam.unsqueeze(-1)).squeeze(-1)
        F = (A * z.clamp(min=0).unsqueeze(-1)).sum(1) - c
        J = (A * (z > 0).to(B.dtype).unsqueeze(-1)).transpose(1, 2) @ A + ridge
        lam = lam - torch.linalg.solve(J, F.unsqueeze(-1)).squeeze(-1)
    P = (B + (A @ lam.unsqueeze(-1)).squeeze(-1)).clamp(min=0)
    ok = ((A * P.unsqueeze(-1)).sum(1) - c).abs().amax(1) < 1e-6
    return torch.where(ok.unsqueeze(1), P, P0), ok


def offsets(fv, mu: torch.Tensor) -> torch.Tensor:
    """``x_j - mu`` for GP^v's support ``x`` and ``q x d`` means: ``q x n x d`` (periodic
    coordinates wrapped to the nearest image)."""
    D = fv.X[0].unsqueeze(0) - mu.unsqueeze(1)
    for i in fv.periodic:
        D[..., i] = torch.remainder(D[..., i] + fv.period / 2, fv.period) - fv.period / 2
    return D


def stochastic_rows(
    variant: str, B: torch.Tensor, fv=None, mu: torch.Tensor | None = None
) -> torch.Tensor:
    """The GP read-out's rows ``B`` (``q x n``) made stochastic: ``simplex`` (the projection),
    ``positive`` (the positive part, renormalised) or ``barycentric`` (the projection that also
    keeps the mean, :func:`barycentric_rows`; it needs GP^v's factor ``fv`` and the ``q x d``
    means ``mu``)."""
    if variant == "simplex":
        return simplex_rows(B)
    if variant == "barycentric":
        P, ok = barycentric_rows(B, offsets(fv, mu))
        CONVERGED.append(float(ok.double().mean()))
        return P
    P = B.clamp(min=0)
    return P / P.sum(1, keepdim=True).clamp(min=1e-300)


CONVERGED: list[float] = []  # per barycentric read-out: the fraction of rows that converged


def _m0(variant: str, y: torch.Tensor) -> torch.Tensor | float:
    return {"zero": 0.0, "ybar": y.mean(), "low": y.min()}[variant]


def install(variant: str, shrunk: list[float]) -> None:
    """Replace the GP read-out by ``variant``'s (any of :data:`VARIANTS` but ``gp``; the split
    ones only in ``act`` or only elsewhere). ``shrunk`` receives, per read-out, the fraction of
    rows the variant changes: ``||b||_1 > 1`` for the bounded ones, a negative weight for the
    stochastic ones (the results' ``fraction_of_rows_shrunk``)."""
    from torchgpvi import value_iteration as vi

    gp_value, gp_operator = vi.QFunction.expected_value, vi.QFunction.policy_operator
    split = SPLIT.get(variant)
    if split is not None:
        variant = "simplex"

    def expected_value(self, mu, var, *, n_images=None, cutoff=0.0):
        if split is not None and IN_ACT[0] != split:
            return gp_value(self, mu, var, n_images=n_images, cutoff=cutoff)
        if len(self.value) == 0:
            return mu.new_zeros(mu.shape[:-1])
        fv = self.value.factor()
        shape = mu.shape if var is None else torch.broadcast_shapes(mu.shape, var.shape)
        batch, d = shape[:-1], mu.shape[-1]
        m2 = mu.expand(*batch, d).reshape(-1, d)
        v2 = torch.zeros_like(m2) if var is None else var.expand(*batch, d).reshape(-1, d)
        W = self._expected_kernel_rows(m2, v2, n_images)  # q x n
        Bt = fv.solve(W.T.unsqueeze(0))[0]  # n x q: the rows b, as columns
        if variant in STOCHASTIC:
            shrunk.append(float((Bt < 0).any(0).double().mean()))
            P = stochastic_rows(variant, Bt.T, fv, m2)
            return (P @ self.value.targets[:, 0]).reshape(batch)
        l1 = Bt.abs().sum(0)
        lam = torch.clamp(1.0 / l1, max=1.0)
        m0 = _m0(variant, self.value.targets[:, 0])
        shrunk.append(float((l1 > 1).double().mean()))
        return (m0 + lam * (W @ fv.alpha[0] - m0 * Bt.sum(0))).reshape(batch)

    def policy_operator(self, actions):
        if split is True:  # the sweep's operator is the GP's
            return gp_operator(self, actions)
        S = self.value.inputs
        with torch.no_grad():
            mu, var = self.next_state(S, actions)
            fv = self.value.factor()
            W = fv.expected_kernel(mu, var)[0]
            B = fv.solve(W.T.unsqueeze(0))[0].T  # m x m
            if variant in STOCHASTIC:
                P = stochastic_rows(variant, B, fv, mu)
                return self.gamma * P, self.reward.expected(mu, var)
            lam = torch.clamp(1.0 / B.abs().sum(1), max=1.0)
            m0 = _m0(variant, self.value.targets[:, 0])
            r = self.reward.expected(mu, var) + self.gamma * m0 * (1 - lam * B.sum(1))
            return self.gamma * lam[:, None] * B, r

    vi.QFunction.expected_value = expected_value
    vi.QFunction.policy_operator = policy_operator


def _row_stats(agent) -> tuple[float, float]:
    """Median ``||b||_1`` and median ``b^T 1`` over the rows of the greedy backup."""
    qf = agent.q_function
    with torch.no_grad():
        A, _ = qf.policy_operator(qf.sweep(agent.action_grid).actions)
        B = A / qf.gamma
    return float(B.abs().sum(1).median()), float(B.sum(1).median())


def run(variant: str, seed: int, episodes: int, overrides: dict | None = None) -> dict:
    torch.set_num_threads(1)
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import pendulum_evaluator
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.training import train

    shrunk: list[float] = []
    if variant != "gp":
        install(variant, shrunk)
    agent = pendulum_agent(seed, background=False, **(overrides or {}))
    if variant in SPLIT:
        act = agent.act

        def act_flagged(*args, **kwargs):
            IN_ACT[0] = True
            try:
                return act(*args, **kwargs)
            finally:
                IN_ACT[0] = False

        agent.act = act_flagged
    rho, clipped, l1, sums = [], [], [], []

    def on_episode(rec) -> None:
        rho.append(agent.backup_spectral_radius())
        clipped.append(agent.guard.clipped_sweeps)
        if variant == "gp":
            a, b = _row_stats(agent)
            l1.append(a)
            sums.append(b)

    recs = train(PaperPendulum(), agent, episodes, evaluate=pendulum_evaluator, seed=seed,
                 on_episode=on_episode)  # fmt: skip
    out = {
        "variant": variant,
        "seed": seed,
        "overrides": overrides or {},
        "rho_by_episode": rho,
        "clipped_sweeps_by_episode": clipped,
        "sweeps": agent.num_sweeps,
        "eval_error_by_episode": [r.eval_error for r in recs],
    }
    if variant == "gp":
        out["median_row_l1_by_episode"] = l1
        out["median_row_sum_by_episode"] = sums
    else:
        out["fraction_of_rows_shrunk"] = sum(shrunk) / max(1, len(shrunk))
    if CONVERGED:
        out["fraction_of_rows_barycentric"] = sum(CONVERGED) / len(CONVERGED)
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS[:4]))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--value-points", type=int, default=None, help="preloaded GP^v states")
    ap.add_argument("--value-budget", type=int, default=None, help="GP^v's budget")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from benchmarks.common import machine, write_json

    over = {k: v for k, v in (("value_points", a.value_points), ("capacity_value", a.value_budget))}
    over = {k: v for k, v in over.items() if v is not None}
    jobs = [(v, s, a.episodes, over) for v in a.variants for s in a.seeds]
    ctx = multiprocessing.get_context("spawn")
    # a fresh process per run: install() replaces the read-out for the whole process
    with ProcessPoolExecutor(a.jobs, mp_context=ctx, max_tasks_per_child=1) as pool:
        runs = list(pool.map(run, *zip(*jobs)))
    for r in runs:
        errs = ", ".join(f"{e:.0f}" for e in r["eval_error_by_episode"])
        rhos = ", ".join(f"{x:.2f}" for x in r["rho_by_episode"])
        clips = r["clipped_sweeps_by_episode"][-1]
        print(f"{r['variant']:5} seed {r['seed']}: rho {rhos} | clips {clips} | error {errs}")
    out = {"machine": machine("cpu"), "args": vars(a), "runs": runs}
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
