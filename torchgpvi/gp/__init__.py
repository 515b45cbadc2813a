"""The GP layer on GPyTorch: exact SE-ARD GPs, uncertain-input moments, online support sets."""

from torchgpvi.gp.exact import FixedQueries, GaussianProcess, Hyperparameters
from torchgpvi.gp.kernels import PeriodicImagesKernel
from torchgpvi.gp.online import OnlineGP
from torchgpvi.gp.trainer import HyperparameterTrainer, TrainingRound

__all__ = [
    "FixedQueries",
    "GaussianProcess",
    "Hyperparameters",
    "HyperparameterTrainer",
    "OnlineGP",
    "PeriodicImagesKernel",
    "TrainingRound",
]
