"""The paper's experiments as library code; the scripts in ``scripts/`` are thin wrappers.

Submodules (import them explicitly, they are not loaded by ``import torchgpvi``):

- :mod:`torchgpvi.experiments.pendulum`: Fig. 1 and Fig. 2 (learning curves over seeds and
  sparsification thresholds, with the DP optimum and GPDP).
- :mod:`torchgpvi.experiments.blimp`: Fig. 3 and Fig. 4 (online altitude control from scratch,
  and re-learning after a loss of buoyancy).

Where the seed x setting runs go (every ``jobs``-taking function here, and the scripts'
``--backend`` option): :func:`use_backend` (``"process"``, a local process pool, the default;
or ``"ray"``, Ray tasks on a local instance or the cluster at ``address``), with the same
results either way.
"""

from torchgpvi._parallel import current_backend, use_backend

__all__ = ["current_backend", "use_backend"]
