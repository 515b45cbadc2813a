"""The GP layer on GPyTorch: exact SE-ARD GPs, uncertain-input moments, online support sets."""

from torchgpvi.gp.exact import GaussianProcess, Hyperparameters
from torchgpvi.gp.kernels import PeriodicImagesKernel
from torchgpvi.gp.online import OnlineGP
from torchgpvi.gp.trainer import HyperparameterTrainer, TrainingRound

__all__ = [
    "GaussianProcess",
    "Hyperparameters",
    "HyperparameterTrainer",
    "OnlineGP",
    "PeriodicImagesKernel",
    "TrainingRound",
]
