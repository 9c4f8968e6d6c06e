"""Shared helpers for the benchmark scripts: environment banner and timing."""

import importlib.metadata as md
import platform
import statistics
import time

import jax


def _installed(name: str) -> bool:
    try:
        md.version(name)
        return True
    except md.PackageNotFoundError:
        return False


def banner(dtype) -> str:
    dev = jax.devices()[0]
    names = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "warp-lang")
    versions = ", ".join(f"{n} {md.version(n)}" for n in names if _installed(n))
    return (f"device: {dev.platform} {dev.device_kind} ({jax.device_count()} device(s)), "
            f"host: {platform.processor() or platform.machine()}, dtype: {dtype}, {versions}")


# An operation's weight in the op counts of throughput.py and kernel_cost.py: a transcendental as 20, a square
# root or division as 10, any other arithmetic as 1.
OP_WEIGHTS = {"sin": 20, "cos": 20, "exp": 20, "tanh": 20, "log": 20, "sqrt": 10, "rsqrt": 10, "div": 10}


def inner_jaxprs(eqn) -> list:
    """The jaxprs inside an equation (a scan's body, a cond's branches, a Pallas kernel's body)."""
    out = []
    for value in eqn.params.values():
        for v in value if isinstance(value, (tuple, list)) else [value]:
            if hasattr(v, "consts") and hasattr(v, "jaxpr"):  # a ClosedJaxpr
                out.append(v.jaxpr)
            elif hasattr(v, "eqns"):
                out.append(v)
    return out


def median_time(fn, repeat=5, number=1) -> float:
    """Median wall time of fn() in s over `repeat` runs of `number` calls (fn must block)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return statistics.median(times)


def plant_step_flops(p_nom, config, settings, reference) -> dict:
    """Arithmetic operations (``OP_WEIGHTS``, a dot product as 2 a multiply-add) of one leg's RK4 plant step
    and of one control period's controller + RLS (the paper's strategy), in p_nom's dtype, from their jaxprs as
    the kernels trace them."""
    import jax.numpy as jnp
    import numpy as np

    import jaxleg
    from jaxleg._scalar import kernel_trace
    arith = {"add", "sub", "mul", "neg", "max", "min", "abs", "select_n", "dot_general"}

    def count(jaxpr):
        total = 0
        for eqn in jaxpr.eqns:
            subs = [count(j) for j in inner_jaxprs(eqn)]
            if subs:  # a cond runs one branch; a scan its body `length` times
                reps = eqn.params.get("length", 1) if eqn.primitive.name == "scan" else 1
                total += reps * (max(subs) if eqn.primitive.name == "cond" else sum(subs))
            name = eqn.primitive.name
            shaped = eqn.outvars and hasattr(eqn.outvars[0].aval, "shape")
            size = int(np.prod(eqn.outvars[0].aval.shape)) if shaped else 1
            if name == "dot_general":
                (lc, _), _ = eqn.params["dimension_numbers"]
                size *= 2 * int(np.prod([eqn.invars[0].aval.shape[d] for d in lc]))
                total += size
            elif name in OP_WEIGHTS:
                total += OP_WEIGHTS[name] * size
            elif name in arith:
                total += size
        return total
    dtype = p_nom.mass.dtype
    q = jnp.zeros(4, dtype)
    with kernel_trace():  # the program a GPU's kernels run (a CPU's square root is Potter's)
        step = jax.make_jaxpr(lambda q, qd, t: jaxleg.plant_step(p_nom, q, qd, t, config.plant_dt))(q, q, q)
        model = jaxleg.make_model("com", p_nom)
        est = jaxleg.rls_sqrt().init(jnp.ones(5, dtype))

        def control(est, q, qd, qdd):
            tau = jaxleg.ctc().torque(model, est.theta_hat, settings.gains, q, qd, reference, 0.1, 0.01)
            return jaxleg.rls_sqrt().update(est, jaxleg.Measurement(jaxleg.regressor(model, q, qd, qdd), tau))
        ctrl = jax.make_jaxpr(control)(est, q, q, q)
        plant, period = count(step.jaxpr), count(ctrl.jaxpr)
    return {"plant_step": plant, "control_period": period, "per_plant_step": plant + period / config.substeps}
