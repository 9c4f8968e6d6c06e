"""The Pallas kernels against the vmapped loop on a real device: one Monte Carlo run twice, compared leg by leg.

    python benchmarks/kernel_agreement.py --out runs/agree -- --scenario realistic --legs 1024 --duration 2

Everything after ``--`` goes to ``python -m jaxleg montecarlo`` (both runs get the same options,
seed included, so the same legs and noise); the first run has ``--kernel xla``, the second
``--kernel pallas``. Prints, per field of DIR/legs.npz, the largest difference relative to the
field's scale, whether the converged legs are the same, and both summaries' final error p50.
The tests compare the two in Pallas' interpreter on the CPU; this is the compiled kernels' check.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from jaxleg.cli import main


def _relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| over the finite entries of both, divided by max |b| (0 where b is all zero); inf where
    a and b are not infinite at the same entries."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return float("inf")
    finite = np.isfinite(b)
    if not finite.any():
        return 0.0
    scale = np.abs(b[finite]).max()
    return float(np.abs(a[finite] - b[finite]).max() / scale) if scale > 0 else float(np.abs(a[finite]).max())


def compare(xla_dir: Path, pallas_dir: Path) -> dict:
    """{field: relative difference} over legs.npz, plus 'converged_equal' and both final-error medians."""
    want, got = np.load(xla_dir / "legs.npz"), np.load(pallas_dir / "legs.npz")
    out = {k: _relative_difference(got[k], want[k]) for k in want.files if k != "index"}
    first = json.loads((xla_dir / "summary.json").read_text())
    converged = lambda legs: np.isfinite(legs["convergence_time"])
    out["converged_equal"] = bool(np.array_equal(converged(got), converged(want)))
    out["legs"] = int(want["index"].shape[0])
    for name, folder in (("xla", xla_dir), ("pallas", pallas_dir)):
        summary = json.loads((folder / "summary.json").read_text())
        out[f"{name}_final_p50"] = summary["final_rel_error"]["p50"]
        out[f"{name}_steps_per_s"], out[f"{name}_compile_s"] = summary["plant_steps_per_s"], summary["compile_s"]
    out["scenario"], out["dtype"], out["devices"] = first["scenario"], first["dtype"], first["devices"]
    return out


def run(argv) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder; the runs go to OUT/xla and OUT/pallas")
    args, montecarlo = parser.parse_known_args(argv)
    montecarlo = [a for a in montecarlo if a != "--"]
    for kernel in ("xla", "pallas"):
        code = main(["montecarlo", *montecarlo, "--kernel", kernel, "--out", str(args.out / kernel)])
        if code:
            return code
    result = compare(args.out / "xla", args.out / "pallas")
    print("kernel agreement (pallas against xla, " + " ".join(montecarlo) + "):")
    for key, value in result.items():
        print(f"  {key}: {value:.3g}" if isinstance(value, float) else f"  {key}: {value}")
    (args.out / "agreement.json").write_text(json.dumps(result, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
