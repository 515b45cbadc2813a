"""torchgpvi: online value iteration with Gaussian processes (Rottmann & Burgard, ICRA 2009)."""

from torchgpvi import errors, settings

__version__ = "0.1.0"

__all__ = ["errors", "settings", "__version__"]
