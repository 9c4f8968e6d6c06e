"""Per-call cost of the leg's dynamics: Lagrangian reference, Newton-Euler fast path, MuJoCo C.

Times inverse dynamics, the mass matrix, forward dynamics and both regressors,
jitted, for one call and vmapped over 1, 1024 and 65536 legs (compile time
apart), next to MuJoCo's mj_inverse and mj_forward from Python in the same run.
With ``--robot panda`` instead: the Franka Panda of example-robot-data through
``jaxleg.robot`` (M, inverse dynamics and the regressor, vmapped over --sizes
states) against Pinocchio's crba, rnea and computeJointTorqueRegressor, one
state a call from Python, in the same process.

    python benchmarks/dynamics.py [--dtype float64] [--sizes 1 1024 65536] [--robot panda]
"""

import argparse
import time

import jax

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dtype", choices=("float32", "float64"), default="float64")
parser.add_argument("--sizes", type=int, nargs="+", default=[1, 1024, 65536])
parser.add_argument("--robot", choices=("leg", "panda"), default="leg")
args = parser.parse_args()
jax.config.update("jax_enable_x64", args.dtype == "float64")

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import jaxleg  # noqa: E402
from _common import banner, median_time  # noqa: E402

dtype = jnp.dtype(args.dtype)
p = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())

FUNCTIONS = {
    "inverse_dynamics": (jaxleg.inverse_dynamics, jaxleg.inverse_dynamics_ne, "qqq"),
    "mass_matrix": (jaxleg.mass_matrix, jaxleg.mass_matrix_ne, "q"),
    "forward_dynamics": (jaxleg.forward_dynamics, jaxleg.forward_dynamics_ne, "qqt"),
    "inertial_regressor": (jaxleg.inertial_regressor, jaxleg.inertial_regressor_ne, "qqq"),
    "com_regressor": (jaxleg.com_regressor, None, "qqq"),
}


def inputs(n, kinds):
    q, qd, qdd = jaxleg.random_states(jax.random.key(0), n, dtype)
    return [q, qd, qdd][: len(kinds)] if kinds != "qqt" else [q, qd, 5.0 * qdd]


def time_one(fn, n, kinds):
    args = inputs(n, kinds)
    batched = jax.jit(jax.vmap(fn, in_axes=(None,) + (0,) * len(args)))
    start = time.perf_counter()
    compiled = batched.lower(p, *args).compile()
    compile_s = time.perf_counter() - start
    run = median_time(lambda: jax.block_until_ready(compiled(p, *args)), repeat=5, number=3 if n > 1 else 50)
    return compile_s, run


def mujoco_times():
    model = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(jaxleg.LegParams.default()))
    data = mujoco.MjData(model)
    q, qd, qdd = (np.asarray(x, np.float64) for x in jaxleg.random_states(jax.random.key(0), 1000))

    def loop(fn, field):
        def go():
            for i in range(1000):
                data.qpos[:], data.qvel[:] = q[i], qd[i]
                getattr(data, field)[:] = qdd[i]
                fn(model, data)
        return median_time(go, repeat=5) / 1000
    return {"inverse_dynamics": loop(mujoco.mj_inverse, "qacc"), "forward_dynamics": loop(mujoco.mj_forward, "ctrl")}


def panda():
    """The Panda's rows: jaxleg.robot vmapped over n states against Pinocchio one state a call."""
    import sysconfig
    from pathlib import Path

    import pinocchio as pin
    path = (Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
            / "panda_description" / "urdf" / "panda.urdf")
    robot = jaxleg.Robot.from_file(path)
    pi = robot.inertials(dtype)
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    print(f"\n{path.name}: nv {robot.nv}, nbody {robot.nbody}; pin {pin.__version__}; us per state, [compile s]")
    zero = jnp.zeros(robot.nv, dtype)
    derivative = {  # the same quantities as derivatives of inverse dynamics, the recursive forms' baseline
        "mass_matrix": lambda q, qd, qdd: jax.jacfwd(
            lambda a: jaxleg.robot.inverse_dynamics(robot, pi, q, zero, a, jnp.zeros(3, dtype)))(zero),
        "inverse_dynamics": lambda q, qd, qdd: jaxleg.robot.lagrangian_torque(robot, pi, q, qd, qdd),
        "inertial_regressor": lambda q, qd, qdd: jax.jacfwd(
            lambda flat: jaxleg.robot.inverse_dynamics(robot, flat.reshape(pi.shape), q, qd, qdd))(pi.ravel())}
    ours = {"mass_matrix": (lambda q, qd, qdd: jaxleg.robot.mass_matrix(robot, pi, q), pin.crba),
            "inverse_dynamics": (lambda q, qd, qdd: jaxleg.robot.inverse_dynamics(robot, pi, q, qd, qdd), pin.rnea),
            "inertial_regressor": (lambda q, qd, qdd: jaxleg.robot.inertial_regressor(robot, q, qd, qdd),
                                   pin.computeJointTorqueRegressor)}
    print("paths: recursive (what the loop uses); jacfwd (M and the regressor as inverse dynamics' derivative in qdd "
          "and in pi); lagrangian (the torque by the Euler-Lagrange equation)")
    for name, (fn, theirs) in ours.items():
        q, qd, qdd = (np.asarray(x, np.float64) for x in jaxleg.robot.random_states(robot, jax.random.key(1), 1000))
        args_of = ((lambda i: (model, data, q[i])) if theirs is pin.crba
                   else (lambda i: (model, data, q[i], qd[i], qdd[i])))

        def loop():
            for i in range(1000):
                theirs(*args_of(i))
        pinocchio_us = median_time(loop, repeat=5) / 1000 * 1e6
        baseline = "lagrangian" if name == "inverse_dynamics" else "jacfwd"
        for path, f in (("recursive", fn), (baseline, derivative[name])):
            cells = []
            for n in args.sizes:
                states = jaxleg.robot.random_states(robot, jax.random.key(0), n, dtype)
                start = time.perf_counter()
                compiled = jax.jit(jax.vmap(f)).lower(*states).compile()
                compile_s = time.perf_counter() - start
                run = median_time(lambda: jax.block_until_ready(compiled(*states)), repeat=5, number=3 if n > 1 else 50)
                cells.append(f"{run / n * 1e6:10.3f} [{compile_s:5.2f} s]")
            print(f"{name:20s} {path:10s} " + " ".join(f"{c:>22s}" for c in cells)
                  + f"   pinocchio {pinocchio_us:8.3f} (python loop, float64)", flush=True)


print(banner(args.dtype))
if args.robot == "panda":
    panda()
    raise SystemExit(0)
mj = mujoco_times()
header = f"{'function':20s} {'path':10s} " + " ".join(f"{'N=' + str(n):>22s}" for n in args.sizes)
print("\nper-call time (us per leg), [compile s]; MuJoCo C from Python: one leg per call, float64")
print(header)
for name, (reference, fast, kinds) in FUNCTIONS.items():
    for path, fn in (("lagrangian", reference), ("newton-e.", fast)):
        if fn is None:
            continue
        cells = []
        for n in args.sizes:
            compile_s, run = time_one(fn, n, kinds)
            cells.append(f"{run / n * 1e6:10.3f} [{compile_s:5.2f} s]")
        print(f"{name:20s} {path:10s} " + " ".join(f"{c:>22s}" for c in cells), flush=True)
    if name in mj:
        print(f"{name:20s} {'mujoco C':10s} {mj[name] * 1e6:10.3f} (python loop, 1 leg per call)")
