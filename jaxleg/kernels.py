"""The Pallas kernels of the closed loop: ``leg_map`` (a per-leg function as a few kernels over a batch of
legs) and ``rollout_legs`` (``rollout_segment`` for a batch, each control step a few kernels)."""

from jaxleg._kernel import KERNEL_BUDGET as KERNEL_BUDGET
from jaxleg._kernel import OverBudget as OverBudget
from jaxleg._kernel import rollout_legs as rollout_legs
from jaxleg._kernel import leg_map as leg_map

__all__ = [
    "KERNEL_BUDGET",
    "leg_map",
    "OverBudget",
    "rollout_legs",
]
