"""One leg, 10 s of the paper's adaptive loop: jaxleg's one-scan rollout against MuJoCo C from Python.

jaxleg: ``rollout`` (computed torque + square-root RLS at 100 Hz, RK4 plant at
1 kHz, true acceleration), compile and first run timed apart from the steady run,
compiled with ``jaxleg.compiler_options()`` and, as the baseline, with XLA's defaults.
MuJoCo: the same controller and RLS, jitted into one JAX call per control
period, driving ``mj_step`` (RK4, 1 ms) on the ``to_mjcf`` model from a Python
loop; ``mj_forward`` before each period gives the true acceleration.

    python benchmarks/closed_loop.py [--dtype float64]
"""

import argparse
import time

import jax

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dtype", choices=("float32", "float64"), default="float64")
args = parser.parse_args()
jax.config.update("jax_enable_x64", args.dtype == "float64")

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import jaxleg  # noqa: E402
from _common import banner, median_time  # noqa: E402

dtype = jnp.dtype(args.dtype)
cast = lambda tree: jax.tree.map(lambda x: x.astype(dtype), tree)
p_nom = cast(jaxleg.LegParams.default())
p_true = p_nom.replace(com=p_nom.com.at[:, 2].multiply(1.2))
ref = jaxleg.default_multisine(dtype=dtype)
config = jaxleg.LoopConfig()
settings = jaxleg.LoopSettings.default(dtype, p0=1e6)
key = jax.random.key(0)
n_plant = config.n_steps * config.substeps

# --- jaxleg rollout ---------------------------------------------------------------------------
start = time.perf_counter()
lowered = jaxleg.rollout.lower(config, p_true, p_nom, ref, settings, key)
trace_s = time.perf_counter() - start
compiled = lowered.compile(jaxleg.compiler_options())
compile_s = time.perf_counter() - start - trace_s
log = jax.block_until_ready(compiled(p_true, p_nom, ref, settings, key))
first_s = time.perf_counter() - start
steady_s = median_time(lambda: jax.block_until_ready(compiled(p_true, p_nom, ref, settings, key)))
# The baseline: the same lowered program under XLA's default options.
start = time.perf_counter()
compiled_default = lowered.compile()
default_compile_s = time.perf_counter() - start
default_steady_s = median_time(lambda: jax.block_until_ready(compiled_default(p_true, p_nom, ref, settings, key)))

# --- the same controller + RLS driving MuJoCo C -------------------------------------------------
model_nom = jaxleg.make_model("com", p_nom)
estimator = jaxleg.rls_sqrt(p0=settings.estimator.p0)
controller = jaxleg.ctc(hold_compensation=True)


@jax.jit
def control_step(est, q, qd, qdd, tau, q1, qd1, t1):
    """RLS update with period k's data, then the torque for period k + 1."""
    est = estimator.update(est, jaxleg.Measurement(jaxleg.regressor(model_nom, q, qd, qdd), tau))
    return est, controller.torque(model_nom, est.theta_hat, settings.gains, q1, qd1, ref, t1, config.control_dt)


@jax.jit
def first_torque(est, q, qd):
    return controller.torque(model_nom, est.theta_hat, settings.gains, q, qd, ref, 0.0, config.control_dt)


mj_model = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(jaxleg.LegParams.default().replace(
    com=np.asarray(p_true.com, np.float64)), timestep=config.plant_dt, integrator="RK4"))
mj_data = mujoco.MjData(mj_model)


def mujoco_loop():
    mujoco.mj_resetData(mj_model, mj_data)
    r0 = ref(0.0)
    mj_data.qpos[:], mj_data.qvel[:] = np.asarray(r0.q), np.asarray(r0.qd)
    est = estimator.init(jnp.ones(5, dtype))
    tau = np.asarray(first_torque(est, mj_data.qpos.astype(dtype), mj_data.qvel.astype(dtype)))
    for k in range(config.n_steps):
        q, qd = mj_data.qpos.copy(), mj_data.qvel.copy()
        mj_data.ctrl[:] = tau
        mujoco.mj_forward(mj_model, mj_data)
        qdd = mj_data.qacc.copy()
        for _ in range(config.substeps):
            mujoco.mj_step(mj_model, mj_data)
        est, tau_next = control_step(est, q, qd, qdd, tau, mj_data.qpos, mj_data.qvel, (k + 1) * config.control_dt)
        tau = np.asarray(tau_next)
    return est


start = time.perf_counter()
est = mujoco_loop()
mj_first_s = time.perf_counter() - start
mj_steady_s = median_time(mujoco_loop, repeat=3)
theta_true = np.asarray(log.theta_true[-1])
mj_error = float(np.linalg.norm(np.asarray(est.theta_hat) - theta_true) / np.linalg.norm(theta_true))

print(banner(args.dtype))
print("one leg, 10 s: 1 000 control steps (ctc + rls-sqrt, com), 10 000 RK4 plant steps")
print("(jaxleg's first call = trace %.2f s + XLA compile %.2f s + first run; JAX's persistent cache "
      "is off here)" % (trace_s, compile_s))
print(f"{'':28s} {'first call s':>12s} {'compile s':>10s} {'steady s':>9s} {'plant steps/s':>14s} {'final error':>11s}")
print(f"{'jaxleg rollout (one scan)':28s} {first_s:12.2f} {trace_s + compile_s:10.2f} {steady_s:9.3f} "
      f"{n_plant / steady_s:14.3g} {float(log.rel_error[-1]):11.2e}")
print(f"{'  with XLA default options':28s} {'-':>12s} {trace_s + default_compile_s:10.2f} {default_steady_s:9.3f} "
      f"{n_plant / default_steady_s:14.3g} {'':>11s}")
print(f"{'MuJoCo C mj_step, py loop':28s} {mj_first_s:12.2f} {'-':>10s} {mj_steady_s:9.3f} "
      f"{n_plant / mj_steady_s:14.3g} {mj_error:11.2e}")
print(f"steady-state ratio jaxleg / MuJoCo loop: {mj_steady_s / steady_s:.2f}x")
