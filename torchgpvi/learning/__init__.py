"""Who learns the agent's transitions, and when: one small contract, two strategies.

* :class:`Learner`: the protocol (``observe``, ``adopt``, ``caught_up``, ``flush``, ``close``,
  ``control_threads``); see :mod:`torchgpvi.learning.base`.
* :class:`InProcessLearner`: learns inside ``observe`` (the default; every loop that is not
  bound to the wall clock).
* :class:`ProcessLearner`: a background process (``background=True``; the real-time pacing).
"""

from torchgpvi.learning.base import Learner, LearnerStats, StepInfo
from torchgpvi.learning.inprocess import InProcessLearner
from torchgpvi.learning.process import ProcessLearner
from torchgpvi.learning.worker import GPState, Publication, merge

__all__ = [
    "GPState",
    "InProcessLearner",
    "Learner",
    "LearnerStats",
    "ProcessLearner",
    "Publication",
    "StepInfo",
    "merge",
]
