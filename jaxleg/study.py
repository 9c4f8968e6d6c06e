"""The sensitivity study: which setting decides whether the paper's strategy converges, cell by cell
(``benchmarks/sensitivity.py`` runs it; docs/statistics.md reads it)."""

from jaxleg._study import SENSITIVITY as SENSITIVITY
from jaxleg._study import TABLE_HEADER as TABLE_HEADER
from jaxleg._study import Cell as Cell
from jaxleg._study import StudySetup as StudySetup
from jaxleg._study import format_row as format_row
from jaxleg._study import reading as reading
from jaxleg._study import run_cell as run_cell
from jaxleg._study import run_cells as run_cells
from jaxleg._study import verdict_ranges as verdict_ranges
from jaxleg._study import tune_excitation as tune_excitation

__all__ = [
    "Cell",
    "format_row",
    "reading",
    "run_cell",
    "run_cells",
    "SENSITIVITY",
    "StudySetup",
    "TABLE_HEADER",
    "tune_excitation",
    "verdict_ranges",
]
