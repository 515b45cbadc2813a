"""Gaussian next-state predictions from the dynamics GP (the first step of eq. 7).

For ``m`` states and a grid of ``p`` actions the dynamics GP predicts the state change at all
``m p`` pairs ``(s, a)``: the next state is ``s' ~ N(mu, diag var)`` with ``mu = s + E[delta]``
(angles wrapped) and ``var`` the predictive variance of the observed change (noise included).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchgpvi.gp.events import Change, SupportTrail
from torchgpvi.gp.fixed_queries import FixedQueries
from torchgpvi.gp.online import OnlineGP
from torchgpvi.utils import wrap_periodic

__all__ = ["NextStateModel", "pairs"]


def pairs(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``m x d`` and ``p x da`` -> ``(m p) x (d + da)``, state-major."""
    m, p = states.shape[0], actions.shape[0]
    return torch.cat(
        [
            states.unsqueeze(1).expand(m, p, states.shape[-1]),
            actions.unsqueeze(0).expand(m, p, actions.shape[-1]),
        ],
        dim=-1,
    ).reshape(m * p, -1)


class NextStateModel:
    """Gaussian next-state predictions from a dynamics GP on inputs ``(s, a)``.

    The GP predicts the state *change* ``delta = s' - s`` (angles: the wrapped change), one output
    per state coordinate.

    Args:
        dynamics: ``OnlineGP`` with ``input_dim = d + da`` and ``num_outputs = d``.
        periodic: angle coordinates of the state.
        include_noise: add the learned noise variance (the next *observed* state's spread).
    """

    def __init__(self, dynamics: OnlineGP, periodic: Sequence[int], include_noise: bool = True):
        self.dynamics = dynamics
        self.periodic = tuple(periodic)
        self.include_noise = include_noise
        self._plan: FixedQueries | None = None
        self._plan_actions: torch.Tensor | None = None  # the grid the plan was built for
        self._support: OnlineGP | None = None  # whose support states the plan's rows are
        self._trail = SupportTrail(0)  # the support's changes since the last call

    def _on_support_change(self, change: Change) -> None:
        self._trail.follow(change)

    def __call__(
        self, states: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``... x d`` states and ``... x da`` actions (broadcast) -> ``(mu, var)``, ``... x d``."""
        batch = torch.broadcast_shapes(states.shape[:-1], actions.shape[:-1])
        s = states.expand(*batch, states.shape[-1])
        a = actions.expand(*batch, actions.shape[-1])
        delta, var = self.dynamics.predict(
            torch.cat([s, a], dim=-1), include_noise=self.include_noise
        )
        mu = wrap_periodic(s + delta, self.periodic)
        return mu, var

    def grid(
        self, states: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-state moments for every ``(state, action)`` pair of ``m x d`` states and
        ``p x da`` actions -> ``(mu, var)``, each ``m x p x d`` (no gradients; nothing kept)."""
        plan = self.dynamics.fixed_queries(pairs(states, actions))
        return self._moments(states, plan)

    def support_grid(
        self, support: OnlineGP, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`grid` of ``support``'s own support states (a value GP's), reusing work across
        calls: ``(mu, var)``, each ``m x p x d``.

        The query-side kernel quantities are kept in a :class:`~torchgpvi.gp.FixedQueries`,
        which follows GP^d's change events (a GP^d that only projected, eq. 9, or appended
        points since costs one matrix product). The query rows follow ``support``'s change
        events: the pairs of its evicted or removed states are dropped (each state's ``p``
        rows, any positions), the new ones appended, and only the new pairs are computed. They
        are kept while the same ``actions`` tensor is passed (the agent's fixed grid; compared
        by identity, never by content); any other builds new queries.
        """
        return self._moments(support.inputs, self.support_plan(support, actions))

    def support_plan(self, support: OnlineGP, actions: torch.Tensor) -> FixedQueries:
        """The :class:`~torchgpvi.gp.FixedQueries` of this model's GP at the pairs of
        ``support``'s states and ``actions`` (state-major, ``m p`` rows), kept and updated
        across calls as :meth:`support_grid` describes (also for a GP on ``(s, a)`` that is not
        a dynamics model: the learned reward's GP^r)."""
        states = support.inputs
        m, p = states.shape[0], actions.shape[0]
        plan, trail = self._plan, self._trail
        reuse = False
        if plan is not None and self._plan_actions is actions and self._support is support:
            m0 = plan.num_queries // p if p else 0
            keep = trail.size - trail.num_new
            if not trail.stale and trail.baseline == m0 and trail.size == m:
                oldest = trail.removed_oldest()
                if oldest is not None:
                    plan.drop_queries(oldest * p)
                else:  # each removed state's p rows
                    rows = trail.removed().unsqueeze(1) * p + torch.arange(p)
                    plan.remove_queries(rows.reshape(-1))
                if m > keep:
                    plan.append_queries(pairs(states[keep:], actions))
                reuse = True
        if not reuse:
            plan = self._plan = self.dynamics.fixed_queries(pairs(states, actions))
        self._follow(support)
        self._plan_actions = actions
        assert plan is not None
        return plan

    def _moments(
        self, states: torch.Tensor, plan: FixedQueries
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, var)``, ``m x p x d`` each, from the plan of ``states`` x a grid."""
        delta, var = plan.predict(include_noise=self.include_noise)
        m, d = states.shape[0], states.shape[-1]
        delta, var = delta.reshape(m, -1, d), var.reshape(m, -1, d)
        mu = wrap_periodic(states.unsqueeze(1) + delta, self.periodic)
        return mu, var

    def forget(self) -> None:
        """Drop the kept queries (after the models moved to another device or dtype); the
        next :meth:`grid` builds them anew."""
        self._plan = self._plan_actions = None
        self._follow(None)

    def _follow(self, support: OnlineGP | None) -> None:
        """Listen to ``support``'s changes from now on (``None``: to nobody)."""
        if support is not self._support:
            if self._support is not None:
                self._support.remove_listener(self._on_support_change)
            if support is not None:
                support.add_listener(self._on_support_change)
            self._support = support
        self._trail = SupportTrail(0 if support is None else len(support))
