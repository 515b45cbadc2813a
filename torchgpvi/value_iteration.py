"""The Bellman backup through uncertain GP predictions (eq. 2, 7, 8) and action selection.

For support states ``S`` (``m x d``) and candidate actions ``A`` (``p x da``) one backup is a few
batched tensor operations, no Python loop over points:

1. the dynamics GP predicts the state change at all ``m p`` pairs ``(s, a)``: the next state is
   ``s' ~ N(mu, diag var)`` with ``mu = s + E[delta]`` (angles wrapped) and ``var`` the
   predictive variance of the observed change (noise included),
2. ``Q(s, a) = I_R(mu, var) + gamma E[V(s')]``: the expected reward in closed form plus the
   moment-matched value-GP mean (eq. 7-8),
3. ``V(s) = max_a Q(s, a)`` (eq. 2).

Because every term is a differentiable tensor, ``Q`` can also be maximised by gradient ascent in
the action (:func:`refine_actions`), projected onto the action bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchgpvi.action_search import grid_vertex, refine_actions
from torchgpvi.errors import InputValidationError
from torchgpvi.gp import moments
from torchgpvi.gp.factor import Factor
from torchgpvi.gp.online import OnlineGP
from torchgpvi.learned_reward import LearnedReward
from torchgpvi.next_state import NextStateModel
from torchgpvi.rewards import Reward
from torchgpvi.utils import wrap_periodic

__all__ = [
    "BackupResult",
    "NextStateModel",
    "PolicyEvaluation",
    "QFunction",
    "grid_vertex",
    "refine_actions",
]


@dataclass(frozen=True)
class BackupResult:
    """One sweep's outcome.

    Attributes:
        values: ``m`` backed-up values ``max_a Q``.
        actions: ``m x da`` greedy actions.
        q: ``m x p`` all Q-values.
        expected_reward: ``m x p`` the ``I_R`` terms.
    """

    values: torch.Tensor
    actions: torch.Tensor
    q: torch.Tensor
    expected_reward: torch.Tensor


@dataclass(frozen=True)
class PolicyEvaluation:
    """The exact evaluation of a fixed policy on GP^v's support (:meth:`QFunction.evaluate_policy`).

    Attributes:
        values: ``m`` targets ``y`` solving ``(I - gamma W_pi K^-1) y = R_pi``.
        radius: 0-dim, the spectral radius of ``gamma W_pi K^-1``.
        contraction: 0-dim bool, ``radius < 1``: only then is ``values`` the limit of repeated
            backups with these actions (and a value function at all); otherwise the system is
            solved but its solution means nothing (the guard's business).
    """

    values: torch.Tensor
    radius: torch.Tensor
    contraction: torch.Tensor


class QFunction:
    """``Q(s, a) = I_R(s') + gamma E[V(s')]`` with ``s' ~ N(mu^d, Sigma^d)`` (eq. 7); with a
    learned reward, ``Q(s, a) = r_hat(s, a) + gamma E[V(s')]`` (:meth:`immediate`).

    **One Q.** :meth:`q_from_moments` is the one formula of ``Q``: the sweep (:meth:`sweep`,
    GPDP's loop through the agent's sweep), ``act`` and ``predict`` (:meth:`at_state`),
    the backup of any states (:meth:`backup`) and gradient refinement (calling the
    Q-function, :func:`refine_actions`) differ only in where the next-state moments come from.

    **Truncation** (the sweeps, :meth:`sweep` and :meth:`backup`). With angle coordinates the eq. 8
    sum runs over periodic images of every GP^v support point (the product form sums ``2M + 2`` per
    point and angle). Where GP^v's angle lengthscale is short against the period, all but the
    nearest image weigh nothing; with ``truncation > 0`` a sweep keeps the fewest images for which
    the ones left out change each support point's ``E[k]`` by at most ``truncation x sf2`` at the
    sweep's next-state variances (:func:`~torchgpvi.gp.moments.images_needed`). ``E[V(s')]``, and so
    ``Q``, then moves by at most ``gamma x truncation x sf2 x ||alpha||_1`` from the full sum. The
    largest next-state variance is read to the host when GP^d's factorisation or the support states
    change (not when GP^d only projected, eq. 9), so most sweeps decide without a sync. ``act`` and
    gradient refinement use the full sum.

    **Repeated sweeps** (:meth:`sweep`: GP^v's own support states). Between two changes of GP^d, of
    GP^v's support states or of its hyperparameters, a sweep is linear in GP^v's targets: ``Q = I_R
    + gamma W alpha`` with ``W[(i, a), j] = E[k(s'_ia, x_j)]`` (``m p x m``) and ``alpha = K^-1 y``.
    When a backup finds the models as the previous backup left them again and its caller says it is
    sweeping repeatedly (``sweep(..., repeated=True)``: GPDP, the learner process's free-time
    sweeps), it keeps ``W`` and ``I_R`` (while ``m p m <= cache_limit`` elements), and every further
    backup on those models is one matrix-vector product instead of the eq. 8 sum (the same ``Q`` to
    round-off). Building ``W`` costs about 2.5 sweeps, so the fixed few sweeps per transition of the
    presets never build it.

    Args:
        next_state: the dynamics model.
        value: the value GP (``OnlineGP`` with one output on states).
        reward: a :class:`~torchgpvi.rewards.Reward` with a closed-form ``expected``, or a
            :class:`~torchgpvi.learned_reward.LearnedReward` (GP^r on ``(s, a)``).
        gamma: discount in ``[0, 1)``.
        truncation: the bound above (``0``: the full sum).
        cache_limit: the most elements of a kept ``W`` (``0``: never keep one).
        cutoff: a CPU sweep also drops each eq. 8 term whose kernel factor is below it
            (:func:`~torchgpvi.gp.moments.sum_exp_products_cutoff`: ``Q`` moves by at most
            ``gamma x cutoff x K x sf2 x ||alpha||_1``, ``K`` images per point; ``0``: off).
        form: how ``E[V(s')]`` is read from GP^v (see **The value read-out**): ``"gp"`` (the
            posterior mean, eq. 8) or ``"averager"``.
        prior_weight: the averager's ``c`` in units of GP^v's prior variance.

    **The value read-out** (:meth:`expected_value`). ``"gp"``: ``E[V(s')] = w(s')^T K^-1 y``
    with ``w_j(s') = E[k(s', x_j)]`` (eq. 8). ``"averager"``: ``E[V(s')] = (w^T y + c ybar) /
    (w^T 1 + c)`` with ``ybar`` the targets' mean and ``c = prior_weight x k(x, x)``: a convex
    combination of the targets (``w_j >= 0``), so the backup ``y -> max_a [I_R + gamma
    V(s'_a)]`` is a ``gamma``-contraction in the sup norm and its greedy linear part is
    ``gamma`` times a row-stochastic matrix (spectral radius exactly ``gamma``). The ratio of
    expectations stands in for the expectation of the ratio (both moments in closed form,
    ``docs/algorithm.md``).
    """

    def __init__(
        self,
        next_state: NextStateModel,
        value: OnlineGP,
        reward: Reward | LearnedReward,
        gamma: float,
        truncation: float = 0.0,
        cache_limit: int = 1 << 23,
        cutoff: float = 0.0,
        form: str = "gp",
        prior_weight: float = 0.1,
    ):
        if form not in ("gp", "averager"):
            raise InputValidationError(f"form: expected 'gp' or 'averager', got {form!r}")
        if not prior_weight > 0.0:
            raise InputValidationError(f"prior_weight: expected > 0, got {prior_weight!r}")
        self.form = form
        self.prior_weight = float(prior_weight)
        self._weights_key: object | None = None  # the factor _weights was built for
        self._weights: torch.Tensor | None = None  # 1 x n x 2: [y, 1]
        self.next_state = next_state
        self.value = value
        self.reward = reward
        self.learned = isinstance(reward, LearnedReward)  # r_hat(s, a), not I_R(s')
        self.gamma = gamma
        self.truncation = float(truncation)
        self.cutoff = float(cutoff)
        self.cache_limit = int(cache_limit)
        self._var_key: tuple[object, ...] | None = None
        self._var_bound: tuple[float, ...] = ()
        self._op_key: tuple[object, ...] | None = None  # the models the last backup saw
        self._op: tuple[torch.Tensor, torch.Tensor] | None = None  # (I_R m x p, W mp x m)
        self._op_seen = 0  # backups on the models of _op_key without a kept W
        self.operator_hits = 0  # backups answered from the kept W (a diagnostic)

    def forget(self) -> None:
        """Drop everything kept between backups (the next-state queries, the variance bound,
        a kept ``W``), e.g. after the models moved to another device or dtype."""
        self.next_state.forget()
        if self.learned:
            self.reward.forget()
        self._var_key, self._var_bound = None, ()
        self._op_key, self._op, self._op_seen = None, None, 0

    def value_images(
        self, states: torch.Tensor, actions: torch.Tensor, var: torch.Tensor
    ) -> int | None:
        """Periodic images per side for GP^v's eq. 8 sum in a backup of ``states`` over
        ``actions`` whose next-state variances are ``var`` (``m x p x d``), under
        :attr:`truncation`; ``None``: GP^v's own number (the full sum).

        The host reads ``var``'s maximum only when GP^d's factorisation, GP^v's support
        states, ``states`` or ``actions`` changed since the last call (see the class docs)."""
        if self.truncation <= 0.0 or len(self.value) == 0:
            return None
        fv = self.value.factor()
        if not fv.periodic:
            return None
        fd = self.next_state.dynamics.factor()
        key = (fd.L, states, actions, self.value.input_version, var.shape)
        old = self._var_key
        if old is None or any(a is not b for a, b in zip(old[:3], key[:3])) or old[3:] != key[3:]:
            d = var.shape[-1]
            self._var_bound = tuple(var.detach().reshape(-1, d).amax(0).tolist())
            self._var_key = key
        return fv.images_needed(self._var_bound, self.truncation)

    def __call__(
        self, states: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``... x d`` and ``... x da`` (broadcast) -> ``(Q, I_R)``, each ``...``."""
        mu, var = self.next_state(states, actions)
        return self.q_from_moments(mu, var, reward=self.immediate(states, actions))

    def immediate(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor | None:
        """A learned reward's ``r_hat(s, a)`` (``... x d``, ``... x da`` -> ``...``;
        :mod:`torchgpvi.learned_reward`), or ``None`` for a closed-form reward of the state,
        whose term is ``I_R`` of the next-state moments."""
        return self.reward(states, actions) if self.learned else None

    def q_from_moments(
        self,
        mu: torch.Tensor,
        var: torch.Tensor,
        *,
        reward: torch.Tensor | None = None,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q, I_R)`` for next-state moments ``mu``, ``var`` (``... x d`` each) -> ``...``:
        the one formula of ``Q`` (eq. 7) that the sweep, ``act``, ``predict`` and GPDP all use.

        Args:
            mu, var: ``... x d`` next-state moments.
            reward: ``...`` the immediate term where it is not of the next state (a learned
                reward's ``r_hat(s, a)``, :meth:`immediate`); default ``I_R(mu, var)``.
            n_images: GP^v's periodic images per side (default all: the full sum).
            cutoff: the per-term cutoff (default none).
        """
        ir = self.reward.expected(mu, var) if reward is None else reward
        if len(self.value) == 0:
            return ir, ir
        ev = self.expected_value(mu, var, n_images=n_images, cutoff=cutoff)
        return ir + self.gamma * ev, ir

    def at_state(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``Q(state, a)`` for one ``d`` state over the ``p x da`` action grid -> ``p`` (no
        autograd): eq. 2's argument in ``act`` and ``predict``.

        The same ``Q`` as ``self(state.unsqueeze(0), actions)[0]`` (the tests hold them to
        round-off), with GP^d's prediction at the ``p`` pairs from its factor's
        :class:`~torchgpvi.gp.factor.ActionGrid` (the action part of the kernel computed once
        per model version and grid: about 60 tensor operations a call, against about 150
        through the general layers; on a CPU that sleeps between control ticks the count is
        what ``act``'s latency is, ``docs/performance.md``). Used in float64 with a non-empty
        GP^d; otherwise through the general path (calling the Q-function).
        """
        dyn = self.next_state.dynamics
        if state.dtype != torch.float64 or len(dyn) == 0:
            return self(state.unsqueeze(0), actions)[0]
        r = self.reward.at_state(state, actions) if self.learned else None
        fd = dyn.factor()
        per = self.next_state.periodic
        mean, latent = fd.at_actions(state, fd.action_grid(actions), per)  # d x p each
        var = latent + fd.noise.view(-1, 1) if self.next_state.include_noise else latent
        mu = state.unsqueeze(0) + mean.transpose(0, 1)  # p x d
        if per:
            mu = wrap_periodic(mu, per, fd.period)
        return self.q_from_moments(mu, var.transpose(0, 1), reward=r)[0]

    def prepare(self, actions: torch.Tensor) -> None:
        """Compute what :meth:`at_state` keeps for the current models now (e.g. in a control
        tick's slack, right after adopting new models) rather than in the next call;
        ``actions``: the grid."""
        dyn = self.next_state.dynamics
        if len(dyn) == 0 or actions.dtype != torch.float64:
            return
        with torch.no_grad():
            dyn.factor().action_grid(actions)
            if len(self.value):
                self.value.factor().support_features()

    # ------------------------------------------------------- the value read-out
    def expected_value(
        self,
        mu: torch.Tensor,
        var: torch.Tensor | None,
        *,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> torch.Tensor:
        """``E[V(s')]`` at ``s' ~ N(mu, diag var)`` (``... x d`` each; ``var=None``: the value
        at ``mu``) -> ``...``, in this Q-function's read-out (see the class docs); 0 for an
        empty GP^v. ``n_images``, ``cutoff``: as in :meth:`q_from_moments`."""
        if len(self.value) == 0:
            return mu.new_zeros(mu.shape[:-1])
        if self.form == "gp" and var is None:
            return self.value.predict(mu)[0][..., 0]
        fv = self.value.factor()
        batch = mu.shape[:-1] if var is None else torch.broadcast_shapes(mu.shape, var.shape)[:-1]
        d = mu.shape[-1]
        m2 = mu.expand(*batch, d).reshape(-1, d)
        v2 = None if var is None else var.expand(*batch, d).reshape(-1, d)
        if self.form == "gp":
            assert v2 is not None
            out = fv.expected_mean(m2, v2, n_images=n_images, cutoff=cutoff)[:, 0]
        else:
            out = self.averaged(fv, m2, v2, n_images=n_images, cutoff=cutoff)
        return out.reshape(batch)

    def averaged(
        self,
        fv: Factor,
        mu: torch.Tensor,
        var: torch.Tensor | None,
        *,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> torch.Tensor:
        """The averager's ``E[V(s')]`` on GP^v's factor ``fv``: ``q x d`` moments -> ``q``.

        ``(w^T y + c ybar) / (w^T 1 + c)`` with ``w = E[k(s', X)]`` (both sums from one set of
        kernel terms, :meth:`~torchgpvi.gp.factor.Factor.expected_columns`)."""
        B = self._value_weights(fv)
        s = fv.expected_columns(mu, var, B, n_images=n_images, cutoff=cutoff)[:, 0]  # q x 2
        c = self.prior_weight * fv.prior_var[0]
        ybar = B[0, :, 0].mean()
        return (s[:, 0] + c * ybar) / (s[:, 1] + c)

    def _value_weights(self, fv: Factor) -> torch.Tensor:
        """``1 x n x 2``: GP^v's targets and ones, kept per factor (new targets, new factor)."""
        if self._weights_key is not fv or self._weights is None:
            y = self.value.targets[:, 0]
            self._weights = torch.stack([y, torch.ones_like(y)], dim=-1).unsqueeze(0)
            self._weights_key = fv
        return self._weights

    def value_at(self, states: torch.Tensor) -> torch.Tensor:
        """``V`` at deterministic ``... x d`` states -> ``...`` (the read-out of
        :meth:`expected_value` with no input variance; 0 for an empty GP^v)."""
        return self.expected_value(states, None)

    def backup(self, states: torch.Tensor, actions: torch.Tensor) -> BackupResult:
        """Greedy backup of any ``m x d`` states over ``p x da`` candidate actions (eq. 2; the
        next-state queries are built anew: for GP^v's own support use :meth:`sweep`).

        Returns:
            :class:`BackupResult`.
        """
        if torch.is_grad_enabled():
            q, ir = self(states.unsqueeze(1), actions.unsqueeze(0))  # m x p
        else:
            mu, var = self.next_state.grid(states, actions)  # m x p x d
            n_images = self.value_images(states, actions, var)
            r = self.immediate(states.unsqueeze(1), actions.unsqueeze(0))
            q, ir = self.q_from_moments(mu, var, reward=r, n_images=n_images, cutoff=self.cutoff)
        values, idx = q.max(dim=1)
        return BackupResult(values, actions[idx], q, ir)

    def sweep(self, actions: torch.Tensor, *, repeated: bool = False) -> BackupResult:
        """Greedy backup of GP^v's own ``m`` support states over the ``p x da`` grid (eq. 2, 8),
        reusing work across calls: the dynamics' query side follows both GPs' change events
        (:meth:`NextStateModel.support_grid`), and repeated sweeps keep ``W`` (see the class
        docs).

        Args:
            actions: ``p x da`` candidate actions (the agent's fixed grid; work is kept while
                the same tensor is passed).
            repeated: the caller is sweeping repeatedly on these models (GPDP): from the second
                such backup on unchanged models ``W`` is built and kept, and the ones after it
                are a matrix-vector product. A kept ``W`` is used whatever ``repeated`` says.

        Returns:
            :class:`BackupResult`.
        """
        states = self.value.inputs
        if torch.is_grad_enabled():
            return self.backup(states, actions)
        key = self._operator_key(actions)
        old = self._op_key
        same = (
            key is not None
            and old is not None
            and all(a is b for a, b in zip(key[:4], old[:4]))
            and key[4:] == old[4:]
        )
        m, p = states.shape[0], actions.shape[0]
        if same and self._op is not None:
            ir, W = self._op
            self.operator_hits += 1
            q = ir + self.gamma * self._kept_values(W).view(m, p)
        else:
            q, ir = self._sweep_q(states, actions, key, same, repeated)
        values, idx = q.max(dim=1)
        return BackupResult(values, actions[idx], q, ir)

    def _operator_key(self, actions: torch.Tensor) -> tuple | None:
        """What a kept ``W`` depends on (``None``: an empty GP^v). The objects themselves are
        held, so compared by identity they cannot be confused with new ones at a reused
        address."""
        value = self.value
        if len(value) == 0:
            return None
        fd, fv = self.next_state.dynamics.factor(), value.factor()  # new ones on any change
        # a factor with new targets keeps L (the support features and W carry over)
        return (
            fd,
            fv.L,
            actions,
            self.reward.cache_key() if self.learned else None,  # a learned reward's I_R moves
            value.input_version,
            self.next_state.include_noise,
            self.truncation,  # the images W sums
        )

    def _sweep_q(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        key: tuple | None,
        same: bool,
        repeated: bool,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q, I_R)``, ``m x p`` each, for :meth:`sweep` without a kept ``W`` (building one
        at the second repeated sweep on unchanged models)."""
        m, p = states.shape[0], actions.shape[0]
        self._op_seen = self._op_seen + 1 if same else 1  # backups on these models so far
        self._op_key, self._op = key, None
        mu, var = self.next_state.support_grid(self.value, actions)  # m x p x d
        n_images = self.value_images(states, actions, var)
        r = self.reward.on_support(self.value, actions) if self.learned else None
        if not repeated or self._op_seen < 2 or m * p * len(self.value) > self.cache_limit:
            return self.q_from_moments(mu, var, reward=r, n_images=n_images, cutoff=self.cutoff)
        # the second backup of repeated sweeps on unchanged models (building W costs about
        # 2.5 sweeps, so the few sweeps per transition of the defaults never pay for it):
        # keep W and I_R for the ones after it
        W = self._expected_kernel_rows(mu.reshape(m * p, -1), var.reshape(m * p, -1), n_images)
        ir = self.reward.expected(mu, var) if r is None else r
        self._op = (ir, W)
        return ir + self.gamma * self._kept_values(W).view(m, p), ir

    def _kept_values(self, W: torch.Tensor) -> torch.Tensor:
        """``E[V(s')]`` from kept kernel rows ``W`` (``q x n``) -> ``q``, in the read-out."""
        fv = self.value.factor()
        if self.form == "gp":
            return torch.mv(W, fv.alpha[0])  # GP^v's one output
        B = self._value_weights(fv)[0]  # n x 2
        s = W @ B
        c = self.prior_weight * fv.prior_var[0]
        return (s[:, 0] + c * B[:, 0].mean()) / (s[:, 1] + c)

    def _expected_kernel_rows(
        self, mu: torch.Tensor, var: torch.Tensor, n_images: int | None
    ) -> torch.Tensor:
        """``W = E[k(s', x)]`` against GP^v's support for ``q x d`` next-state moments:
        ``q x m``, built in row blocks of about 2 MiB of temporaries (images summed)."""
        fv = self.value.factor()
        per = fv.kernel_kwargs
        if n_images is not None:
            per = {**per, "n_images": n_images}
        f = fv.support_features(per["n_images"]) if moments.uses_product_form(mu) else None
        q, n = mu.shape[0], fv.num_data
        rows = max(16, (1 << 18) // max(1, (f.images if f is not None else 1) * n))
        W = mu.new_empty(q, n)
        for i in range(0, q, rows):
            j = min(q, i + rows)
            W[i:j] = moments.expected_kernel(
                mu[i:j], var[i:j], fv.X, fv.lengthscale, fv.outputscale, **per, features=f
            )[0]
        return W

    def evaluate_policy(self, actions: torch.Tensor) -> PolicyEvaluation:
        """Exact policy evaluation on GP^v's support (Rasmussen & Kuss 2004): the targets that
        backing up with fixed ``actions`` (``m x da``, one per support state) converges to.

        With ``W_pi[i, j] = E[k(s'_i, x_j)]`` at the next states of ``(x_i, a_i)`` and
        ``R_pi[i] = I_R(s'_i)``, the backup is ``y -> R_pi + gamma W_pi K^-1 y``; its fixed point
        solves ``(I - gamma W_pi K^-1) y = R_pi``. ``O(m^3)``: a solve and an eigenvalue
        decomposition of an ``m x m`` matrix (the radius says whether the fixed point is one
        the backups reach, see :class:`PolicyEvaluation`).

        Returns:
            :class:`PolicyEvaluation` (``values`` are zeros for an empty GP^v).
        """
        S = self.value.inputs
        m = S.shape[0]
        if m == 0:
            z = S.new_zeros(())
            return PolicyEvaluation(S.new_zeros(0), z, torch.ones((), dtype=torch.bool))
        if actions.shape[0] != m:
            raise InputValidationError(
                f"actions: expected {m} rows (one per GP^v support state), got {actions.shape[0]}"
            )
        with torch.no_grad():
            A, r = self.policy_operator(actions)
            radius = torch.linalg.eigvals(A).abs().max()
            eye = torch.eye(m, dtype=S.dtype, device=S.device)
            y = torch.linalg.solve(eye - A, r)
        return PolicyEvaluation(y, radius, radius < 1.0)

    def policy_operator(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The backup with fixed ``actions`` (``m x da``) at GP^v's ``m`` support states as
        ``y -> R_pi + A y``: ``(A, R_pi)`` (``m x m``, ``m``) with ``R_pi[i] = I_R(s'_i)`` and,
        for ``W_pi[i, j] = E[k(s'_i, x_j)]``, ``A = gamma W_pi K^-1`` (the GP read-out) or
        ``A = gamma (W_pi + c/m 1 1^T) / (W_pi 1 + c)`` row by row (the averager:
        non-negative rows summing to ``gamma``). No autograd."""
        S = self.value.inputs
        with torch.no_grad():
            mu, var = self.next_state(S, actions)
            fv = self.value.factor()
            W = fv.expected_kernel(mu, var)[0]  # m x m
            if self.form == "gp":
                A = self.gamma * fv.solve(W.T.unsqueeze(0))[0].T
            else:  # (W + c/m 1 1^T) / (W 1 + c): row-stochastic
                c = self.prior_weight * fv.prior_var[0]
                m = W.shape[0]
                A = self.gamma * (W + c / m) / (W.sum(1, keepdim=True) + c)
            r = self.immediate(S, actions)
            return A, self.reward.expected(mu, var) if r is None else r

    def spectral_radius(self, actions: torch.Tensor) -> torch.Tensor:
        """Spectral radius of the greedy backup's linear part ``y -> A y``
        (:meth:`policy_operator`: ``gamma W_pi K^-1`` for the GP read-out; exactly ``gamma``
        for the averager, whose ``A`` is ``gamma`` times a row-stochastic matrix).

        ``W_pi[i, j] = E[k(s'_i, x_j)]`` over GP^v's support states ``x`` with the greedy action
        at each (from a backup over ``actions``, ``p x da``). Below 1 the backup is a
        contraction for the current greedy policy. ``O(m^3)``: a diagnostic, not for every step.

        Returns:
            a scalar tensor (0 for an empty GP^v).
        """
        S = self.value.inputs
        if S.shape[0] == 0:
            return S.new_zeros(())
        with torch.no_grad():
            A, _ = self.policy_operator(self.sweep(actions).actions)
            return torch.linalg.eigvals(A).abs().max()
