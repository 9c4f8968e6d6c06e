"""Gradient-based tuning of the adaptive loop (excitation, gains, estimator settings) with optax, and the
held-out evaluation of what it tuned."""

from jaxleg._tuning import LOSSES as LOSSES
from jaxleg._tuning import TuneConfig as TuneConfig
from jaxleg._tuning import TuneResult as TuneResult
from jaxleg._tuning import Tunable as Tunable
from jaxleg._tuning import apply as apply
from jaxleg._tuning import evaluate_heldout as evaluate_heldout
from jaxleg._tuning import grad_check as grad_check
from jaxleg._tuning import information_loss as information_loss
from jaxleg._tuning import loss as loss
from jaxleg._tuning import training_legs as training_legs
from jaxleg._tuning import tunable_from as tunable_from
from jaxleg._tuning import tune as tune

__all__ = [
    "apply",
    "evaluate_heldout",
    "grad_check",
    "information_loss",
    "loss",
    "LOSSES",
    "training_legs",
    "Tunable",
    "tunable_from",
    "tune",
    "TuneConfig",
    "TuneResult",
]
