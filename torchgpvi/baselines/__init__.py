"""What the paper compares against: DP on the true model, and GPDP-style offline value iteration.

See :mod:`torchgpvi.baselines.dp` and :mod:`torchgpvi.baselines.gpdp`.
"""

from __future__ import annotations

from torchgpvi.baselines.dp import DPInfo, DPPolicy, DPProblem, StateGrid, solve_dp
from torchgpvi.baselines.gpdp import GPDPResult, solve_gpdp

__all__ = ["DPInfo", "DPPolicy", "DPProblem", "GPDPResult", "StateGrid", "solve_dp", "solve_gpdp"]
