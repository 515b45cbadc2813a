"""The GP layer on GPyTorch: exact SE-ARD GPs, their factorisation, uncertain-input moments,
cached fixed-query predictions, online support sets and background hyperparameter training."""

from torchgpvi.gp.events import Change
from torchgpvi.gp.exact import GaussianProcess
from torchgpvi.gp.factor import Factor
from torchgpvi.gp.fixed_queries import FixedQueries
from torchgpvi.gp.kernels import PeriodicImagesKernel
from torchgpvi.gp.model import GPConfig, Hyperparameters
from torchgpvi.gp.online import OnlineGP, Snapshot
from torchgpvi.gp.trainer import HyperparameterTrainer, TrainingRound

__all__ = [
    "Change",
    "Factor",
    "FixedQueries",
    "GPConfig",
    "GaussianProcess",
    "Hyperparameters",
    "HyperparameterTrainer",
    "OnlineGP",
    "PeriodicImagesKernel",
    "Snapshot",
    "TrainingRound",
]
