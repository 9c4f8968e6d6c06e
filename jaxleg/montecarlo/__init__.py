"""Monte Carlo over perturbed legs: the rollout vmapped and sharded, in resumable chunks, and its statistics.

The legs are cut into chunks of ``chunk`` legs and the run into chunks of
``time_chunk`` control steps. Each piece runs as one jitted program: the legs
of a chunk are split into blocks of ``block`` legs, the blocks sharded over all
``jax.devices()`` (``shard_map``) and each block vmapped, so every leg is
computed by the same program whatever the number of devices: results are bit
for bit those of one device. One exception, measured with jax 0.10.2: in float32
on a CPU with XLA's older fusion emitters (``compiler_options()``, which the Monte
Carlo's programs do not ask for; the test suite's ``XLA_FLAGS`` do), one device and
several agree only to float32's rounding, which the adaptive loop grows to about
1e-5 in the final relative errors. XLA compiles a one-device program unpartitioned,
and those emitters then make slightly different code. Any two counts above one
still agree bit for bit, as do all counts in float64 or with XLA's default options.

After each piece the loop's state and the statistics so far are written to
``DIR`` atomically (``_output.RunFolder``: one writer at a time, every file checked
before any work); a rerun with the same folder and configuration resumes from there,
so an interruption loses at most the piece in flight. ``DIR/config.json`` pins
everything that defines the result (the configuration, the loop settings, the
nominal leg, the reference's values, the versions): a folder written under
others is refused, naming what differs.

The statistics are over all legs. A leg converges at the first control step
from which its relative error stays below ``tol`` to the end, and only if it
stays below for at least the last ``hold`` steps; a leg that never does, or that
diverged, counts as never converged (+inf) in every percentile, and a
percentile that falls on such a leg is reported as null.

Modules: ``_config`` (what defines a result), ``_stats`` (per-leg statistics),
``_summary`` (the summary and its intervals), ``_programs`` (the compiled programs,
their cache, the kernel choice), ``_output`` (the folder), ``_run`` (``run_monte_carlo``).
"""

from jaxleg._defaults import auto_chunk as auto_chunk
from jaxleg._folder import FolderError as FolderError
from jaxleg.montecarlo._config import DEFAULT_HOLD_S as DEFAULT_HOLD_S
from jaxleg.montecarlo._config import ERROR_STRIDE as ERROR_STRIDE
from jaxleg.montecarlo._config import KERNELS as KERNELS
from jaxleg.montecarlo._config import Convergence as Convergence
from jaxleg.montecarlo._config import Execution as Execution
from jaxleg.montecarlo._config import MonteCarloConfig as MonteCarloConfig
from jaxleg.montecarlo._config import Population as Population
from jaxleg.montecarlo._output import IDENTIFIABILITY as IDENTIFIABILITY
from jaxleg.montecarlo._output import available_bytes as available_bytes
from jaxleg.montecarlo._output import pinned as pinned
from jaxleg.montecarlo._output import read_stats as read_stats
from jaxleg.montecarlo._output import read_well_determined as read_well_determined
from jaxleg.montecarlo._programs import kernel_choice as kernel_choice
from jaxleg.montecarlo._run import run_monte_carlo as run_monte_carlo
from jaxleg.montecarlo._stats import TRACKING_WINDOW_S as TRACKING_WINDOW_S
from jaxleg.montecarlo._stats import Criteria as Criteria
from jaxleg.montecarlo._stats import LegStats as LegStats
from jaxleg.montecarlo._stats import Readout as Readout
from jaxleg.montecarlo._stats import criteria as criteria
from jaxleg.montecarlo._stats import leg_stats as leg_stats
from jaxleg.montecarlo._stats import readout as readout
from jaxleg.montecarlo._summary import Z95 as Z95
from jaxleg.montecarlo._summary import format_fraction as format_fraction
from jaxleg.montecarlo._summary import format_summary as format_summary
from jaxleg.montecarlo._summary import identifiability_summary as identifiability_summary
from jaxleg.montecarlo._summary import leg_table as leg_table
from jaxleg.montecarlo._summary import quantile_interval as quantile_interval
from jaxleg.montecarlo._summary import summarise as summarise
from jaxleg.montecarlo._summary import summary_of_table as summary_of_table
from jaxleg.montecarlo._summary import wilson_interval as wilson_interval

__all__ = [
    "DEFAULT_HOLD_S", "ERROR_STRIDE", "IDENTIFIABILITY", "KERNELS", "TRACKING_WINDOW_S", "Z95",
    "Convergence", "Criteria", "Execution", "FolderError", "LegStats", "MonteCarloConfig", "Population", "Readout",
    "auto_chunk", "available_bytes", "criteria", "format_fraction", "format_summary", "identifiability_summary",
    "kernel_choice", "leg_stats", "leg_table", "pinned", "quantile_interval", "read_stats",
    "read_well_determined", "readout", "run_monte_carlo", "summarise", "summary_of_table", "wilson_interval",
]
