"""The GP layer on GPyTorch: exact SE-ARD GPs, uncertain-input moments, online support sets."""

from torchgpvi.gp.exact import GaussianProcess, Hyperparameters
from torchgpvi.gp.kernels import PeriodicImagesKernel

__all__ = ["GaussianProcess", "Hyperparameters", "PeriodicImagesKernel"]
