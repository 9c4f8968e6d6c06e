"""The sensitivity study of the paper's strategy, one factor at a time around the realistic scenario.

    python benchmarks/sensitivity.py --legs 16384 --duration 5 --dtype float32 --out runs/sensitivity   # a GPU
    python benchmarks/sensitivity.py --legs 64 --duration 3 --out runs/sensitivity                     # this CPU

Each cell of ``jaxleg.study.SENSITIVITY`` is a Monte Carlo over the same legs (seed --seed): each
plant effect alone and together (0 to 2x), position and velocity noise, the tolerance, the mass
spread, the well-determined cutoff, the duration, the excitation (the paper's quintic, the
default multi-sine, a multi-sine designed first by tune's information loss to raise the weakest
directions, or read from a ``tune`` summary with --tuned), the acceleration source, the
forgetting factor and the strategy (with and without friction columns). A cell whose values
equal an earlier cell's (the baseline appears once per factor) is that run, not a second one.
Prints a markdown table (``jaxleg.study.TABLE_HEADER``) with the device, versions, dtype
and seed above it, and writes OUT/sensitivity.json and one Monte Carlo folder per distinct run.
OUT/sensitivity.json is rewritten (atomically) after the tuning and after every cell, with
"complete" false until the last: run the same command again and it takes the tuned multi-sine
and the finished rows from there; one written with other settings (legs, duration, dtype, seed,
tuning, versions, device) is refused, not mixed in.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxleg._reports import versions as _versions
from jaxleg._io import write_atomic


def _tuned_coefficients(path: Path, error) -> dict:
    """A tune summary's (or a sensitivity.json's) tuned multi-sine coefficients, checked; error(message) if not."""
    try:
        found = json.loads(path.read_text())
        tuned = found["tuned"] if "tuned" in found else {"sin_coef": found["tuned_sin_coef"],
                                                         "cos_coef": found["tuned_cos_coef"]}
        coefficients = {k: np.asarray(tuned[k], float) for k in ("sin_coef", "cos_coef")}
    except (OSError, ValueError, KeyError, TypeError) as failure:
        error(f"{path} is not a tune summary.json or a sensitivity.json with a tuned multi-sine "
              f"({type(failure).__name__}: {failure})")
    shapes = {k: v.shape for k, v in coefficients.items()}
    if len(set(shapes.values())) != 1 or coefficients["sin_coef"].ndim != 2 or coefficients["sin_coef"].shape[0] != 4:
        error(f"{path}: tuned coefficients of shapes {shapes}; expected two equal (4, H)")
    if not all(np.all(np.isfinite(v)) for v in coefficients.values()):
        error(f"{path}: tuned coefficients are not finite")
    return coefficients


def options(argv=None) -> argparse.Namespace:
    """The options, every one checked before any work (argparse's one-line error and status 2 if not)."""
    from jaxleg.cli._options import number as _number
    from jaxleg._defaults import CONTROL_DT
    from jaxleg.montecarlo import DEFAULT_HOLD_S

    parser = argparse.ArgumentParser(prog="sensitivity.py", description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--legs", type=_number("--legs", int, 1, 2**31, closed=(True, False)), default=256)
    parser.add_argument("--duration", type=_number("--duration", float, DEFAULT_HOLD_S, 3600.0, closed=(True, True)),
                        default=5.0, help=f"simulated s per leg, at least the {DEFAULT_HOLD_S:g} s hold")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    parser.add_argument("--seed", type=_number("--seed", int, 0, 2**63, closed=(True, False)), default=0)
    parser.add_argument("--tuned", type=Path, default=None, help="a `jaxleg tune` summary.json to take the tuned "
                        "multi-sine from (default: tune one here first)")
    parser.add_argument("--tune-iters", type=_number("--tune-iters", int, 0, 10**6, closed=(True, True)), default=20)
    parser.add_argument("--tune-loss", choices=("error", "information"), default="information",
                        help="design by the information loss (default) or tune through the closed loop")
    parser.add_argument("--chunk", type=_number("--chunk", int, 0, 2**31, closed=(True, False)), default=0,
                        help="legs per chunk (0: all)")
    parser.add_argument("--kernel", choices=("auto", "xla", "pallas"), default="auto",
                        help="as montecarlo's --kernel")
    parser.add_argument("--out", type=Path, default=Path("runs/sensitivity"))
    args = parser.parse_args(argv)
    steps = args.duration / CONTROL_DT
    if abs(steps - round(steps)) > 1e-9 * steps:
        parser.error(f"argument --duration: {args.duration!r} s is not a whole number of control periods "
                     f"({CONTROL_DT:g} s)")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"argument --out: {args.out} is a file; expected a folder")
    if args.tuned is not None:
        args.tuned_coefficients = _tuned_coefficients(args.tuned, lambda m: parser.error(f"argument --tuned: {m}"))
    path, args.previous = args.out / "sensitivity.json", None
    if path.exists():
        try:
            args.previous = json.loads(path.read_text())
            assert isinstance(args.previous["settings"], dict) and isinstance(args.previous["rows"], list)
        except (OSError, ValueError, KeyError, TypeError, AssertionError):
            parser.error(f"argument --out: {path} is damaged (not a sensitivity.json); delete it, or choose another "
                         "--out")
        args.previous_coefficients = _tuned_coefficients(
            path, lambda m: parser.error(f"argument --out: {m}; delete it, or choose another --out"))
    return args


def main(argv=None) -> int:
    args = options(argv)

    import jax
    jax.config.update("jax_enable_x64", args.dtype == "float64")
    import jax.numpy as jnp

    import jaxleg
    from jaxleg import _study  # the cells and their runner (notebook 05 calls the same, CPU-sized)

    dtype = jnp.dtype(args.dtype)
    p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
    setup = _study.StudySetup(p_nom, args.legs, args.duration, None, seed=args.seed, chunk=args.chunk,
                              kernel=args.kernel)
    device = jax.devices()[0]
    versions = _versions()  # jax, jaxlib, jaxleg, mujoco, mujoco-mjx: the Monte Carlo's summary.json's
    settings = {"device": f"{device.platform}:{device.device_kind}", "dtype": args.dtype, "seed": args.seed,
                "legs": args.legs, "duration_s": args.duration, "kernel": args.kernel, "versions": versions,
                "tuned_from": str(args.tuned) if args.tuned else f"{args.tune_loss}, {args.tune_iters} iters"}
    path, previous = args.out / "sensitivity.json", args.previous
    if previous is not None and previous["settings"] != settings:
        differ = sorted(k for k in {**settings, **previous["settings"]}
                        if previous["settings"].get(k) != settings.get(k))
        print(f"sensitivity.py: error: argument --out: {path} holds a run with other settings (differs in {differ}; "
              "a resume never mixes configurations): choose another --out", file=sys.stderr)
        return 2
    start = time.perf_counter()
    if previous is not None:
        base = jaxleg.default_multisine(dtype=dtype)
        reference = base._replace(sin_coef=jnp.asarray(args.previous_coefficients["sin_coef"], dtype),
                                  cos_coef=jnp.asarray(args.previous_coefficients["cos_coef"], dtype))
        source = previous["tuned_source"]
    elif args.tuned is not None:
        tuned = args.tuned_coefficients
        base = jaxleg.default_multisine(dtype=dtype)
        reference = base._replace(sin_coef=jnp.asarray(tuned["sin_coef"], dtype),
                                  cos_coef=jnp.asarray(tuned["cos_coef"], dtype))
        source = str(args.tuned)
    else:
        reference = _study.tune_excitation(setup, iters=args.tune_iters, loss=args.tune_loss)
        source = (f"designed here by the information loss, {args.tune_iters} Adam steps" if args.tune_loss ==
                  "information" else f"tuned here (error loss): 8 legs of seed {args.seed + 100}, 1 s episodes, "
                  f"{args.tune_iters} Adam steps")
    setup = setup._replace(tuned=reference)
    tune_s = time.perf_counter() - start

    print(f"device {settings['device']}, {args.dtype}, seed {args.seed}, {args.legs} legs a cell, "
          f"{args.duration:g} s, versions {versions}; tuned multi-sine: {source} ({tune_s:.0f} s)", flush=True)
    print(_study.TABLE_HEADER, flush=True)
    done = {(r["factor"], r["level"]): r for r in (previous or {}).get("rows", [])}
    result = {"settings": settings, "tuned_source": source, "tuned_sin_coef": np.asarray(reference.sin_coef).tolist(),
              "tuned_cos_coef": np.asarray(reference.cos_coef).tolist(), "rows": [], "complete": False}
    save = lambda: write_atomic(path, lambda f: f.write(json.dumps(result, indent=2).encode()))
    args.out.mkdir(parents=True, exist_ok=True)
    save()
    notes = {"run": "", "earlier": ", from the earlier run", "same": ", the same run as an earlier cell"}
    try:
        for i, (cell, row, how) in enumerate(_study.run_cells(setup, args.out, done)):
            result["rows"].append(row)
            result["complete"] = i == len(_study.SENSITIVITY) - 1
            save()
            print(_study.format_row(row) + f"  <!-- compile {row['compile_s']:.0f} s, run {row['run_s']:.1f} s"
                  + notes[how] + " -->", flush=True)
    except jaxleg.montecarlo.FolderError as error:  # a cell's folder left by a run of other options
        print(f"sensitivity.py: error: argument --out: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
