"""What the paper compares against: the optimal policy by dynamic programming on the true model.

See :mod:`torchgpvi.baselines.dp`.
"""

from __future__ import annotations

from torchgpvi.baselines.dp import DPInfo, DPPolicy, DPProblem, StateGrid, solve_dp

__all__ = ["DPInfo", "DPPolicy", "DPProblem", "StateGrid", "solve_dp"]
