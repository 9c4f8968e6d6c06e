"""Closed-loop throughput: the JAX plant, the MJX plant (closed and open loop) and mujoco.rollout, one process.

    python benchmarks/throughput.py --legs 256 1024 --duration 1 --cpu-devices 2   # this CPU
    python benchmarks/throughput.py --legs 16384 65536 --duration 10 --threads 16   # a GPU host

Rows (leg plant steps per second = legs x control steps x substeps / wall s, best of --repeat):
  jax closed   jaxleg's rollout (computed torque + square-root RLS at 100 Hz, RK4 at 1 kHz)
               vmapped over perturbed legs, reduced to per-leg statistics on the device
  jax default  the same compiled with XLA's default options instead of jaxleg.compiler_options()
               (every other row's); only where those options are not empty
  jax sharded  the same with the legs split over all JAX devices (shard_map); on CPU, with
               --cpu-devices 2, one device per core as mujoco.rollout's 2 threads
  jax unrolled the same with rollout(..., unroll=True): RK4 stages written out
  jax pallas   the same loop by jaxleg.kernels.rollout_legs: each control step of a block of 128 legs runs as
               four Pallas kernels (GPU only; legs a multiple of 128)
  mjx closed   the same rollout with the MJX plant (LoopConfig(plant="mjx"))
  mjx open     MJX alone: a PD torque plus nominal gravity (_mjwarp.hold_law) per 10 ms hold, then 10
               mjx.step; no model, no estimator
  mjx-warp closed  the same rollout with MJX's Warp implementation as the plant
               (mjx_base_model(..., impl="warp"); float32; needs warp-lang)
  mjwarp open  native MuJoCo Warp, one world per leg with its own inertials (set_const per world): the
               same torque per 10 ms hold, then 10 RK4 steps, one period captured as a CUDA graph on a GPU
               (benchmarks/_mjwarp.py; float32; needs warp-lang); checked against MuJoCo C on 4 legs
  mj.rollout   MuJoCo C's threaded mujoco.rollout, RK4, open loop, constant torque (CPU only)
With --chunk C, more legs than C run as n / C calls of one program compiled for C legs, one after
another (the scaling curve to 1 048 576 legs); "MiB/leg" is that program's device memory
(arguments, outputs and temporaries, from XLA's memory analysis) per leg.
Every leg must stay finite; the table says how many did. Also prints the operation count of one
plant step and the resulting fraction of --peak-flops.
"""

import argparse
import importlib.util
import json
import time

import jax

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--legs", type=int, nargs="+", default=[256, 1024])
parser.add_argument("--duration", type=float, default=1.0, help="simulated s per episode")
parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
parser.add_argument("--threads", type=int, default=2, help="mujoco.rollout threads")
parser.add_argument("--cpu-devices", type=int, default=1, help="split the CPU into this many JAX devices")
parser.add_argument("--repeat", type=int, default=2)
parser.add_argument("--skip", nargs="*", default=[],
                    choices=("jax", "jax-default", "jax-sharded", "jax-unrolled", "jax-pallas", "mjx-closed", "mjx-open",
                             "mjx-warp-closed", "mjwarp-open", "rollout"))
parser.add_argument("--chunk", type=int, default=None, help="legs per program call; more legs run as several calls")
parser.add_argument("--peak-flops", type=float, default=None,
                    help="the device's peak float32/64 (non-tensor) FLOP/s, for the %% of limit column")
parser.add_argument("--out", default=None, help="write the rows as JSON here")
args = parser.parse_args()
jax.config.update("jax_enable_x64", args.dtype == "float64")
jax.config.update("jax_num_cpu_devices", args.cpu_devices)

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

import jaxleg  # noqa: E402
import _mjwarp  # noqa: E402
from _common import banner, plant_step_flops  # noqa: E402

dtype = jnp.dtype(args.dtype)
p_nom = jax.tree.map(lambda x: x.astype(dtype), jaxleg.LegParams.default())
ref = jaxleg.default_multisine(dtype=dtype)
settings = jaxleg.LoopSettings.default(dtype, p0=1e6)
config = jaxleg.LoopConfig(n_steps=int(round(args.duration / 0.01)))
steps_per_leg = config.n_steps * config.substeps


def timed(fn, chunks, options=None):
    """(compile s, best run s, output, bytes per leg) of jit(fn) run over every operand tuple of chunks in turn.

    The chunks have equal shapes: one program, compiled with XLA options ``options``; output is the chunks'
    outputs concatenated along the legs.
    """
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*chunks[0]).compile(options)
    compile_s = time.perf_counter() - start
    memory = compiled.memory_analysis()
    per_leg = (float("nan") if memory is None else
               (memory.argument_size_in_bytes + memory.output_size_in_bytes + memory.temp_size_in_bytes)
               / jax.tree.leaves(chunks[0])[0].shape[0])
    best, outs = np.inf, None
    for _ in range(args.repeat):
        start = time.perf_counter()
        outs = [compiled(*operands) for operands in chunks]
        jax.block_until_ready(outs)
        best = min(best, time.perf_counter() - start)
    return compile_s, best, jax.tree.map(lambda *x: jnp.concatenate(x), *outs), per_leg


def leg_keys(legs):
    return jax.random.split(jax.random.key(1), legs.mass.shape[0])


def closed_loop(loop, mjx_model=None, unroll=False):
    def run(legs, keys=None):
        def one(p, key):
            log = jaxleg.rollout(loop, p, p_nom, ref, settings, key, None, mjx_model, unroll=unroll)
            ok = ~log.diverged[-1] & jnp.all(jnp.isfinite(log.q[-1]))
            return ok, log.rel_error[-1]
        return jax.vmap(one)(legs, leg_keys(legs) if keys is None else keys)
    return run


def sharded(run):
    """run(legs, keys) with the legs and their keys split evenly over all JAX devices."""
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("legs",))
    spec = jax.sharding.PartitionSpec("legs")
    split = jax.shard_map(run, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)
    return lambda legs: split(legs, leg_keys(legs))


def pallas_loop(legs):
    keys = leg_keys(legs)
    state = jax.vmap(lambda p, k: jaxleg.initial_state(config, p, p_nom, ref, settings, k))(legs, keys)
    state, log = jaxleg.kernels.rollout_legs(config, legs, p_nom, ref, settings, state, 0)
    return ~log.diverged[:, -1] & jnp.all(jnp.isfinite(log.q[:, -1]), axis=-1), log.rel_error[:, -1]


def mjx_open(base):
    r0 = ref(jnp.zeros((), dtype))
    kp, kd, q_ref, g = (jnp.asarray(a, dtype) for a in _mjwarp.hold_law(p_nom, ref, settings.gains, config))

    def run(legs):
        def one(p):
            model = jaxleg.mjx.leg_model(base, p)
            data = mjx.make_data(base).replace(qpos=r0.q, qvel=r0.qd)

            def hold(k, d):
                d = d.replace(ctrl=kp * (q_ref[k] - d.qpos) - kd * d.qvel + g[k])
                return jax.lax.fori_loop(0, config.substeps, lambda _, d: mjx.step(model, d), d)
            d = jax.lax.fori_loop(0, config.n_steps, hold, data)
            return jnp.all(jnp.isfinite(d.qpos)), jnp.zeros((), dtype)
        return jax.vmap(one)(legs)
    return run


def mj_rollout(n_legs):
    """mujoco.rollout of n_legs RK4 legs from reference(0), constant gravity-holding torque."""
    from mujoco import rollout
    model = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(jaxleg.LegParams.default(), timestep=config.plant_dt))
    data = [mujoco.MjData(model) for _ in range(args.threads)]
    r0 = ref(0.0)
    data[0].qpos[:], data[0].qvel[:] = np.asarray(r0.q), np.asarray(r0.qd)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data[0], state, spec)
    hold = np.asarray(jaxleg.gravity_torque(jaxleg.LegParams.default(), np.asarray(r0.q, np.float64)))
    initial = np.tile(state, (n_legs, 1))
    control = np.tile(hold, (n_legs, 1, 1))
    rollout.rollout(model, data, initial[:2], control[:2], nstep=10)  # warm the thread pool
    best = np.inf
    for _ in range(args.repeat):
        start = time.perf_counter()
        states, _ = rollout.rollout(model, data, initial, control, nstep=steps_per_leg)
        best = min(best, time.perf_counter() - start)
    return best, int(np.sum(np.all(np.isfinite(states[:, -1]), axis=-1)))


print(banner(args.dtype))
print(f"episodes of {args.duration:g} s: {config.n_steps} control steps x {config.substeps} RK4 substeps per leg")
flops = plant_step_flops(p_nom, config, settings, ref)
print(f"operations per leg plant step (jaxpr count, sin/cos as 20): plant {flops['plant_step']}, controller + RLS "
      f"{flops['control_period']} per period, {flops['per_plant_step']:.0f} per plant step in all")
rows = []
base = jaxleg.mjx_base_model(p_nom, config)
warp_missing = None if importlib.util.find_spec("warp") else "needs warp-lang: pip install 'mujoco-mjx[warp]'"
if args.dtype != "float32":
    warp_missing = "MuJoCo Warp steps in float32 only"
base_warp = None if warp_missing else jaxleg.mjx_base_model(p_nom, config, impl="warp")


def skip_reason(key: str, n: int, chunk: int):
    """Why variant key does not run for n legs (None where it runs)."""
    if key in args.skip:
        return ""
    if key == "jax-pallas" and jax.default_backend() == "cpu":
        return "a GPU kernel; on CPU it would run in Pallas' interpreter"
    if key == "jax-default" and not jaxleg.compiler_options():
        return ""  # the same program as jax closed
    if key == "jax-sharded" and (jax.device_count() == 1 or chunk % jax.device_count()):
        return ""
    if key in ("mjx-warp-closed", "mjwarp-open"):
        return warp_missing
    return None


def record(name, n, run_s, compile_s, finite, bytes_per_leg=float("nan")):
    rows.append(dict(variant=name, legs=n, steps_per_s=n * steps_per_leg / run_s, compile_s=compile_s,
                     run_s=run_s, finite=finite, mib_per_leg=bytes_per_leg / 2**20))
    print(f"  {name:15s} {n:7d} legs: {rows[-1]['steps_per_s']:.3g} leg steps/s, compile {compile_s:.1f} s, "
          f"run {run_s:.2f} s, {finite}/{n} finite", end="", flush=True)


for n in args.legs:
    chunk = min(n, args.chunk or n)
    if n % chunk:
        raise SystemExit(f"--legs {n} is not a multiple of --chunk {chunk}")
    legs = jaxleg.perturb(jax.random.key(0), p_nom, n, com_spread=0.2)
    chunks = [(jax.tree.map(lambda x: x[i:i + chunk], legs),) for i in range(0, n, chunk)]
    variants = {"jax": ("jax closed", closed_loop(config)),
                "jax-default": ("jax default", closed_loop(config)),
                "jax-sharded": ("jax sharded", sharded(closed_loop(config))),
                "jax-unrolled": ("jax unrolled", closed_loop(config, unroll=True)),
                "jax-pallas": ("jax pallas", pallas_loop),
                "mjx-closed": ("mjx closed", closed_loop(config._replace(plant="mjx"), base)),
                "mjx-warp-closed": ("mjx-warp closed", closed_loop(config._replace(plant="mjx"), base_warp)),
                "mjx-open": ("mjx open", mjx_open(base))}
    finals = {}
    for key, (name, fn) in variants.items():
        reason = skip_reason(key, n, chunk)
        if reason:
            print(f"  {name}: skipped ({reason})")
        if reason is not None:
            continue
        try:
            compile_s, run_s, (ok, final), per_leg = timed(fn, chunks, options=None if key == "jax-default" else
                                                           jaxleg.compiler_options())
        except Exception as error:  # a benchmark reports a variant that cannot run and goes on
            print(f"  {name:15s} {n:7d} legs: FAILED {type(error).__name__}: {str(error)[:2000]}", flush=True)
            continue
        finals[name] = np.asarray(final)
        record(name, n, run_s, compile_s, int(np.sum(np.asarray(ok))), per_leg)
        print(f", {per_leg / 2**10:.1f} KiB/leg, final rel. error p50 {np.median(finals[name]):.3g}", flush=True)
    for name in ("jax default", "jax sharded", "jax unrolled", "jax pallas", "mjx closed", "mjx-warp closed"):
        if name in finals and "jax closed" in finals:
            print(f"  final rel. error, {name} against jax closed, same legs: max |difference| "
                  f"{np.max(np.abs(finals[name] - finals['jax closed'])):.2g}", flush=True)
    reason = skip_reason("mjwarp-open", n, chunk)
    if reason is None:
        warp = _mjwarp.open_loop(legs, p_nom, ref, settings.gains, config, args.repeat)
        record("mjwarp open", n, warp["run_s"], warp["setup_s"], warp["finite"])
        print(f" (compile = model, data, graph), max |q - MuJoCo C's| at the end, 4 legs: {warp['c_gap_rad']:.2g} rad",
              flush=True)
    elif reason:
        print(f"  mjwarp open: skipped ({reason})")
    if "rollout" not in args.skip:
        run_s, finite = mj_rollout(n)
        record(f"mj.rollout x{args.threads}", n, run_s, 0.0, finite)
        print(flush=True)

print(f"\n{'variant':16s} {'legs':>7s} {'leg steps/s':>12s} {'compile s':>10s} {'finite':>9s} "
      f"{'vs mjx closed':>13s} {'vs mjwarp open':>14s} {'vs mj.rollout':>13s} {'% of limit':>10s} {'KiB/leg':>8s}")
for r in rows:
    same = {x["variant"]: x["steps_per_s"] for x in rows if x["legs"] == r["legs"]}
    mjx_c, mjwarp = same.get("mjx closed"), same.get("mjwarp open")
    roll = next((v for k, v in same.items() if k.startswith("mj.rollout")), None)
    ratio = lambda b: f"{r['steps_per_s'] / b:.2f}x" if b else "-"
    limit = (f"{100 * r['steps_per_s'] * flops['per_plant_step'] / args.peak_flops:.2f}"
             if args.peak_flops and r["variant"].startswith("jax") else "-")
    print(f"{r['variant']:16s} {r['legs']:7d} {r['steps_per_s']:12.3g} {r['compile_s']:10.1f} "
          f"{r['finite']:>5d}/{r['legs']:<3d} {ratio(mjx_c):>13s} {ratio(mjwarp):>14s} {ratio(roll):>13s} {limit:>10s} "
          f"{r['mib_per_leg'] * 2**10:8.1f}")
if args.out:
    with open(args.out, "w") as f:
        json.dump({"banner": banner(args.dtype), "flops": flops, "rows": rows, "duration_s": args.duration}, f,
                  indent=2)
