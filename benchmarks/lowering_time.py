"""How long the Pallas loop takes to trace, lower and compile, per strategy; the lowering with and without
``_compat.remember_no_tt_module`` (the remembered search for a "tt" dialect module), in one process.

    python benchmarks/lowering_time.py                                   # every strategy
    python benchmarks/lowering_time.py --only "realistic, inertial + rls-physical"

For each strategy (``kernel_cost.py``'s), ``jaxleg.kernels.rollout_legs`` over --steps control steps of --legs
legs is traced and lowered for CUDA (no GPU needed: the Triton kernels are lowered on the host), first
with MLIR searching sys.path for the dialect module at every Triton value, as jax does by itself, then
with the search remembered. On a GPU the second lowering is also compiled; the compile time is the
host's lowering plus XLA's and Triton's compilers. Each row also counts the kernels' operands and the
loop's state rows that a kernel updates in place (``input_output_aliases``).
"""

import argparse
import json
import pathlib
import time

import jax

from jaxleg._defaults import PALLAS_BLOCK
from jaxleg._kernel import _pallas
from jaxleg._kernel._leg_map import rows_of

from _common import banner, inner_jaxprs
from kernel_cost import strategies, strategy_run


def kernel_operands(jaxpr) -> int:
    """The operands (inputs and outputs) of the Pallas kernels in jaxpr, a loop's once: each a BlockSpec
    that Pallas traces and a pointer that Triton lowers on its own."""
    return sum(len(eqn.invars) + len(eqn.outvars) if eqn.primitive.name == "pallas_call"
               else sum(kernel_operands(inner) for inner in inner_jaxprs(eqn)) for eqn in jaxpr.eqns)


def carry_in_place(jaxpr) -> int:
    """The kernel outputs in jaxpr that overwrite an input's array (``input_output_aliases``; the loop's state
    rows updated in place), a loop's once."""
    return sum(len(eqn.params["input_output_aliases"]) if eqn.primitive.name == "pallas_call"
               else sum(carry_in_place(inner) for inner in inner_jaxprs(eqn)) for eqn in jaxpr.eqns)


def lowered(loop, reference, settings, legs: int, steps: int):
    """(trace s, lower s, the traced jaxpr, the state's rows, the Lowered) of rollout_legs for one strategy,
    lowered for CUDA."""
    rollout, state = strategy_run(loop, reference, settings, legs, steps, block=PALLAS_BLOCK)
    start = time.perf_counter()
    traced = jax.jit(rollout).trace(state)
    middle = time.perf_counter()
    low = traced.lower(lowering_platforms=("cuda",))
    return middle - start, time.perf_counter() - middle, traced.jaxpr.jaxpr, len(rows_of(state)), low


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", type=int, default=PALLAS_BLOCK * 2)
    parser.add_argument("--steps", type=int, default=5, help="control steps (the scan's length; its body is "
                        "lowered once)")
    parser.add_argument("--only", nargs="*", default=None, help="these strategies alone, by their names")
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    gpu = jax.default_backend() == "gpu"
    print(banner("float32"))
    chosen = {k: v for k, v in strategies().items() if not args.only or k in args.only}
    remember = _pallas.remember_no_tt_module
    rows = {name: {} for name in chosen}
    for mode in ("searched", "remembered"):  # the search can be remembered, not forgotten: this order
        _pallas.remember_no_tt_module = remember if mode == "remembered" else (lambda: None)
        for name, (loop, reference, settings) in chosen.items():
            trace_s, lower_s, jaxpr, state_rows, low = lowered(loop, reference, settings, args.legs,
                                                               args.steps)
            rows[name].update({f"trace_s_{mode}": trace_s, f"lower_s_{mode}": lower_s,
                               "kernel_operands": kernel_operands(jaxpr), "state_rows": state_rows,
                               "state_rows_in_place": carry_in_place(jaxpr)})
            if gpu and mode == "remembered":
                start = time.perf_counter()
                low.compile()
                rows[name]["compile_s"] = time.perf_counter() - start
    _pallas.remember_no_tt_module = remember
    print("| strategy | trace s | lower s, searched | lower s, remembered | ratio | compile s, remembered | "
          "kernel operands a control step | state rows updated in place |\n|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        compile_s = f"{r['compile_s']:.1f}" if "compile_s" in r else "no GPU"
        print(f"| {name} | {r['trace_s_remembered']:.1f} | {r['lower_s_searched']:.1f} | "
              f"{r['lower_s_remembered']:.1f} | {r['lower_s_searched'] / r['lower_s_remembered']:.1f}x | "
              f"{compile_s} | {r['kernel_operands']} | {r['state_rows_in_place']} of {r['state_rows']} |")
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps({"banner": banner("float32"), "legs": args.legs,
                                                      "steps": args.steps, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
