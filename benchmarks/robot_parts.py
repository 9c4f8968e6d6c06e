"""Where a robot's control step spends its time on this CPU: microseconds per arm of each part, vmapped.

    python benchmarks/robot_parts.py                   # the Panda of example-robot-data, 1 024 arms, float32
    python benchmarks/robot_parts.py --arms 256 --robot PATH
    python benchmarks/robot_parts.py --robot leg       # the paper's leg on its tree (its CoM model's regressor)

One CPU device (``JAX_NUM_CPU_DEVICES=1`` unless set), one process; each part jitted on its own, its compile
excluded, the median of 5 timed calls: forward dynamics (the plant's, four a plant step), one RK4 plant step
of 1 ms, the base-parameter regressor and the model's torque (once a control step each), and the square-root
RLS update with the step's nv torques in each of its two forms ("columns": Carlson's, what a GPU and the
kernels run; "whole": Potter's, what a CPU runs), on the same regressors. Also the operations XLA compiled for
the mass matrix against those the traced function has (``multiply`` and ``add`` counted in each): a compiled
count above the traced one is work XLA repeats.
"""

import argparse
import collections
import os
import re
import sys
from pathlib import Path

os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import banner, median_time  # noqa: E402

import jaxleg  # noqa: E402
from jaxleg import _controllers, _estimators, _newton_euler, _plant, _tree  # noqa: E402


def _panda() -> str:
    import importlib.util
    spec = importlib.util.find_spec("cmeel")
    if spec is None:
        raise SystemExit("--robot: example-robot-data is not installed (pip install -e '.[test]'); name a file")
    root = Path(spec.submodule_search_locations[0]).parent / "cmeel.prefix/share/example-robot-data/robots"
    return str(root / "panda_description" / "urdf" / "panda.urdf")


def _counts(fn, *args) -> tuple[int, int]:
    """(multiplies and adds XLA compiled for fn vmapped over args, those of fn's jaxpr for one arm)."""
    text = jax.jit(jax.vmap(fn)).lower(*args).compile().as_text()
    ops = collections.Counter(re.findall(r"= \S+ (\w+)\(", text))
    eqns = collections.Counter(e.primitive.name for e in jax.make_jaxpr(fn)(*(a[0] for a in args)).jaxpr.eqns)
    return ops["multiply"] + ops["add"], eqns["mul"] + eqns["add"]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default=None, help="an MJCF or URDF (default: example-robot-data's Panda), "
                        "or 'leg': the paper's leg")
    parser.add_argument("--arms", type=int, default=1024)
    args = parser.parse_args(argv)
    dtype = jnp.float32
    leg = args.robot == "leg"
    robot = jaxleg.Robot.leg() if leg else jaxleg.Robot.from_file(args.robot or _panda())
    n, params = args.arms, "com" if leg else "base"
    q, qd, qdd = _tree.random_states(robot, jax.random.key(0), n, dtype)
    if leg:  # each leg its own LegParams (lengths included), as the plant has them
        p = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
        arms = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape) + 0, p)
        pis = jnp.broadcast_to(jaxleg.inertial_parameters(p).reshape(2, 10), (n, 2, 10)) + 0
    else:
        p = robot.params(dtype)
        pis = jnp.broadcast_to(p.pi, (n,) + p.pi.shape) + 0  # each arm its own inertials, as the plant has them
        arms = jaxleg.robot.RobotParams(robot, pis)
    model, theta = _controllers.make_model(params, p), _controllers.nominal_theta(params, p)
    y = jax.random.normal(jax.random.key(1), (n, robot.nv, theta.shape[0]), dtype)
    tau = jax.random.normal(jax.random.key(2), (n, robot.nv), dtype)
    state = jax.vmap(lambda _: _estimators.rls_sqrt(p0=1e6).init(theta))(jnp.arange(n))
    parts = {
        "forward dynamics": (lambda a, q, qd, t: _newton_euler.forward_dynamics_ne(a, q, qd, t), (arms, q, qd, qdd)),
        "RK4 plant step": (lambda a, q, qd, t: _plant.plant_step(a, q, qd, t, 1e-3)[:2], (arms, q, qd, qdd)),
        f"regressor ({params})": (lambda q, qd, a: _controllers.regressor(model, q, qd, a), (q, qd, qdd)),
        "model torque": (lambda q, qd, a: _controllers.model_torque(model, theta, q, qd, a), (q, qd, qdd)),
    }
    for form in ("columns", "whole"):
        parts[f"rls-sqrt update, {form}"] = (
            lambda s, y, t, form=form: _estimators._sqrt_update(s, y, t, 1.0, 1.0, jnp.inf, form), (state, y, tau))
    print(banner("float32"))
    print(f"{robot.name}: nv {robot.nv}, nbody {robot.nbody}, {theta.shape[0]} {params} parameters, {n} arms vmapped")
    result = {"robot": robot.name, "arms": n, "us_per_arm": {}}
    for name, (fn, inputs) in parts.items():
        run = jax.jit(jax.vmap(fn))
        try:
            jax.block_until_ready(run(*inputs))
        except TypeError as error:  # code from before the two forms (a before/after run): no form argument
            print(f"{name:28s} not in this code ({error})")
            continue
        us = median_time(lambda: jax.block_until_ready(run(*inputs))) / n * 1e6
        result["us_per_arm"][name] = us
        print(f"{name:28s} {us:8.3f} us per arm")
    result["mass_matrix"] = _mass_matrix_both_ways(robot, pis, q, n)
    return result


def _mass_matrix_both_ways(robot, pis, q, n) -> dict:
    """The mass matrix with each level of its recursions computed once (``_scalar.materialize``, the code as it
    is) and without (materialize made the identity: XLA's fusion alone): time and operations compiled."""
    try:
        from jaxleg import _scalar
    except ImportError:  # code from before the scalar dynamics (a before/after run)
        print("mass matrix: no _scalar.materialize in this code")
        return {}
    out, keep = {}, _scalar.materialize
    for name, stage in (("once", keep), ("fusion alone", lambda tree: tree)):
        _scalar.materialize = stage
        try:
            fn = lambda pi, q: _tree.mass_matrix(robot, pi, q)
            run = jax.jit(jax.vmap(fn))
            jax.block_until_ready(run(pis, q))
            us = median_time(lambda: jax.block_until_ready(run(pis, q))) / n * 1e6
            compiled, traced = _counts(fn, pis, q)
        finally:
            _scalar.materialize = keep
        out[name] = {"us_per_arm": us, "compiled": compiled, "traced": traced}
        print(f"mass matrix, {name:12s} {us:8.3f} us per arm, {compiled} multiplies and adds compiled for the "
              f"{traced} traced ({compiled / traced:.2f}x)")
    return out


if __name__ == "__main__":
    main()
