"""What the Pallas kernels of one control step cost a leg, per strategy: traced here, no GPU needed.

    python benchmarks/kernel_cost.py                       # every strategy of the sensitivity study
    python benchmarks/kernel_cost.py --max-ops 1000 4000   # the same with other kernel lengths

For each strategy (the sensitivity study's cells: the realistic baseline and its strategies,
plus the ideal scenario), the control step that ``jaxleg.kernels.rollout_legs`` runs is traced in
Pallas' interpreter on one block of legs, and its kernels are read: how many a control step,
the arithmetic inside them (``_common.OP_WEIGHTS``, as ``throughput.py`` weighs a jaxpr; loops
counted per trip; after the interpreter's constant folding, so what the GPU executes), and the bytes of leg values the
kernels load and store (the state, and the values live across each cut: the rows a kernel touches, not
the whole of a stacked operand it reads a few rows of). With
--peak-flops and --bandwidth (an H100's by default), the two limits on leg plant steps per
second that follow: arithmetic / peak, and bytes / bandwidth.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxleg
from jaxleg import _study
from jaxleg._defaults import PALLAS_BLOCK
from jaxleg._kernel import _leg_map

from jaxleg._kernel._compat import Literal, is_ref
from jaxleg._kernel._partition import constants

from _common import OP_WEIGHTS, inner_jaxprs

MOVES = {"broadcast_in_dim", "reshape", "squeeze", "convert_element_type", "copy", "copy_p", "get", "swap", "load",
         "store", "iota", "concatenate", "slice", "dynamic_slice"}  # data movement, not arithmetic


def cost(jaxpr, block: int, in_kernel: bool = False) -> tuple[int, int, float]:
    """(kernels launched, weighted operations a leg, bytes a leg the kernels load and store) of running jaxpr."""
    kernels, ops, moved = 0, 0, 0.0
    for eqn in jaxpr.eqns:
        name, inner = eqn.primitive.name, inner_jaxprs(eqn)
        if name == "pallas_call":
            _, body_ops, body_moved = cost(inner[0], block, in_kernel=True)
            kernels, ops, moved = kernels + 1, ops + body_ops, moved + body_moved
        elif inner:
            parts = [cost(j, block, in_kernel) for j in inner]
            trips = eqn.params.get("length", 1) if name == "scan" else 1
            pick = max if name == "cond" else sum
            kernels += trips * pick(p[0] for p in parts)
            ops += trips * pick(p[1] for p in parts)
            moved += trips * pick(p[2] for p in parts)
        elif in_kernel and name in ("get", "swap"):  # a load or store of block legs: the rows a kernel touches
            aval = eqn.outvars[0].aval
            moved += int(np.prod(aval.shape)) * aval.dtype.itemsize / block
        elif in_kernel and name not in MOVES:
            ops += OP_WEIGHTS.get(name, 1)
    return kernels, ops, moved


def most_live(jaxpr) -> int:
    """The most values live at once in jaxpr, in its order (a loop adds its body's most): a kernel's
    register demand, a value of a leg a register of its thread (Triton may reorder; ptxas spills past 255).

    The kernel's refs (its operands' addresses) and its constants (immediates) are not counted.
    """
    free = constants(jaxpr) | {v for v in jaxpr.invars if is_ref(v)}
    last = {}
    for n, eqn in enumerate(jaxpr.eqns):
        last.update((v, n) for v in eqn.invars if not isinstance(v, Literal))
    last.update((v, len(jaxpr.eqns)) for v in jaxpr.outvars if not isinstance(v, Literal))
    live = {v for v in jaxpr.invars if v in last and v not in free}
    most = len(live)
    for n, eqn in enumerate(jaxpr.eqns):
        most = max(most, len(live) + max((most_live(j) for j in inner_jaxprs(eqn)), default=0))
        live = {v for v in live | set(eqn.outvars) if last.get(v, -1) > n and v not in free}
        most = max(most, len(live))
    return most


def kernel_live(jaxpr) -> list[int]:
    """most_live of each Pallas kernel in jaxpr, in launch order (a loop's kernels once)."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            out.append(most_live(inner_jaxprs(eqn)[0]))
        else:
            for inner in inner_jaxprs(eqn):
                out.extend(kernel_live(inner))
    return out


def strategies() -> dict:
    """{name: (LoopConfig, reference, LoopSettings)}: the ideal scenario and the study's strategy cells."""
    setup = _study.StudySetup(jaxleg.LegParams.default(), legs=1, duration=0.01, tuned=None)
    cells = {cell.level: cell for cell in jaxleg.study.SENSITIVITY if cell.factor == "strategy"}
    out = {}
    for level, cell in cells.items():
        config, reference, settings = _study.cell_config(cell, setup)
        out[f"realistic, {level}"] = (config.loop, reference, settings)
    ideal = jaxleg.scenarios.scenario("ideal")
    config, reference, _ = _study.cell_config(cells["com + rls-sqrt"], setup)
    out["ideal, com + rls-sqrt"] = (config.loop._replace(accel=ideal.accel), reference,
                                    jaxleg.LoopSettings.default(p0=jaxleg.DEFAULT_P0["rls-sqrt"]))
    return out


def strategy_run(loop, reference, settings, legs: int, steps: int, **options):
    """(run, state): run(state) is ``rollout_legs`` of one strategy over steps control steps of legs
    perturbed legs (seeded), options (block, interpret, max_ops) passed on; state its initial state."""
    loop = loop._replace(n_steps=steps)
    p_nom = jaxleg.LegParams.default()
    p_true = jaxleg.perturb(jax.random.key(1), p_nom, legs)
    keys = jax.random.split(jax.random.key(2), legs)
    state = jax.vmap(lambda p, k: jaxleg.initial_state(loop, p, p_nom, reference, settings, k))(p_true, keys)
    run = lambda st: jaxleg.kernels.rollout_legs(loop, p_true, p_nom, reference, settings, st, 0, keys=keys, **options)
    return run, state


def control_step_cost(loop, reference, settings, block: int, max_ops: int) -> tuple[int, int, float, list[int]]:
    """cost() of one control step of rollout_legs on block legs, its kernels at most max_ops long, and
    each kernel's most_live."""
    run, state = strategy_run(loop, reference, settings, block, 1, block=block, interpret=True, max_ops=max_ops)
    jaxpr = jax.make_jaxpr(run)(state).jaxpr
    return (*cost(jaxpr, block), kernel_live(jaxpr))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-ops", type=int, nargs="+", default=[_leg_map.KERNEL_OPS],
                        help="operations on leg vectors per kernel at most (jaxleg's default: %(default)s)")
    parser.add_argument("--only", nargs="*", default=None, help="these strategies alone, by their names")
    parser.add_argument("--peak-flops", type=float, default=6.7e13, help="FLOP/s (default: an H100's float32, "
                        "CUDA cores, a fused multiply-add as 2)")
    parser.add_argument("--bandwidth", type=float, default=3.35e12, help="bytes/s (default: an H100's HBM3)")
    args = parser.parse_args(argv)
    substeps = jaxleg.LoopConfig().substeps
    print(f"jax {jax.__version__}, float32 unless x64 is on ({jnp.zeros(()).dtype}); limits at {args.peak_flops:.3g} "
          f"FLOP/s and {args.bandwidth:.3g} B/s; {substeps} plant steps a control step")
    print("| strategy | max_ops | kernels a control step | operations a leg plant step | bytes a leg plant step "
          "| compute limit | memory limit | trace s | most live values in a kernel |\n|---|---|---|---|---|---|---|---|---|")
    for name, (loop, reference, settings) in strategies().items():
        if args.only and name not in args.only:
            continue
        for max_ops in args.max_ops:
            start = time.perf_counter()
            kernels, ops, moved, live = control_step_cost(loop, reference, settings, PALLAS_BLOCK, max_ops)
            ops_step, bytes_step = ops / substeps, moved / substeps
            print(f"| {name} | {max_ops} | {kernels} | {ops_step:.0f} | {bytes_step:.0f} | "
                  f"{args.peak_flops / ops_step:.3g} | {args.bandwidth / bytes_step:.3g} | "
                  f"{time.perf_counter() - start:.1f} | {max(live)} ({sum(x > 255 for x in live)} of {len(live)} "
                  "over 255) |", flush=True)


if __name__ == "__main__":
    main()
