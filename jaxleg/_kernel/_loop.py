"""The closed loop driven by kernels: each control step of a batch of legs one ``row_map`` call."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg import _step, _xla
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._step import Log, LoopState, Setup, as_setup, make_setup
from jaxleg._kernel._leg_map import KERNEL_OPS, one_leg, row_map, rows_of, tree_of
from jaxleg._measurement import known_zero, standard_noise
from jaxleg._params import LegParams
from jaxleg._types import Keys


def rollout_legs(config: LoopConfig, p_true: LegParams, p_nom: LegParams | Setup, reference, settings: LoopSettings,
                 state: LoopState, k0, *, keys: Keys | None = None, block: int = 128, interpret: bool = False,
                 max_ops: int = KERNEL_OPS, backend: str = "pallas", budget: int | None = None
                 ) -> tuple[LoopState, Log]:
    """``rollout_segment`` for a batch of legs, each control step a few Pallas kernels (``jaxleg.kernels.leg_map``).

    The loop carries the state in the kernels' layout, a (legs,) row per element
    (``_leg_map.row_map``), so only the noise is made between two steps' kernels.

    p_true, state and keys (each leg's measurement-noise key, as ``rollout``'s key;
    needed only with noise) lead with the legs axis (a multiple of block, or fewer
    legs than block and a power of 2); so does the returned Log, whose fields t,
    qd, qdd, tau, trace_p and pred_error are left empty (). p_nom, reference and
    settings are shared by all legs and must be concrete: they are folded into
    the kernel's code, so a new value compiles a new kernel. p_nom may be its
    ``Setup``, as in ``rollout``. Only the "jax" plant; the Monte Carlo's
    ``--kernel pallas``. The noise is drawn outside the kernels, each step's for
    all legs at once, from the same keys as ``rollout``'s: the same draws.
    ``interpret`` runs the kernel in Pallas' interpreter (CPU tests; called outside
    jit, step by step, each kernel compiled once on its own, so that a robot's long
    step compiles at all); ``max_ops`` is ``leg_map``'s longest kernel (operations
    on leg vectors); ``backend="xla"`` runs the same element-by-element program
    without Pallas (``leg_map``'s). With a budget, a control step of more operations
    on leg vectors raises ``OverBudget`` before anything is compiled (``KERNEL_BUDGET``).
    """
    if config.plant != "jax":
        raise ValueError(f"config.plant = {config.plant!r}; expected 'jax' for rollout_legs")
    sensor = settings.sensor
    noisy = not (known_zero(sensor.q_noise) and known_zero(sensor.qd_noise))
    if noisy and keys is None:
        raise ValueError(f"keys = None with settings.sensor.q_noise = {sensor.q_noise}, qd_noise = {sensor.qd_noise}; "
                         "expected each leg's noise key (legs,) for a run with measurement noise")
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((p_nom, reference, settings))):
        raise ValueError("p_nom, reference and settings: expected concrete arrays for rollout_legs, not traced ones "
                         "(close over them instead of passing them into jit)")
    if isinstance(p_nom, Setup):
        setup = as_setup(config, p_nom)
    else:  # one program compiled and run now (op by op it compiled some 160 small ones); the kernels fold it in
        setup = jax.jit(make_setup, static_argnums=0).lower(config, p_nom).compile(_xla.compiler_options())(p_nom)
    with jax.ensure_compile_time_eval():  # computed now, once (even under jit): the kernels fold the results in
        laws = _step.make_laws(config, setup, reference, settings)
    per_leg = jax.vmap(lambda p: _step.plant_leg(config, setup, laws, p, settings))(p_true)
    dtype = setup.theta_nom.dtype

    def one(k, leg, st, z):
        st, row = _step.step_function(setup, laws, leg, reference, settings, lambda _: z)(st, k)
        return st, row._replace(t=(), qd=(), qdd=(), tau=(), trace_p=(), pred_error=())

    legs = p_true.mass.shape[0]
    joints = reference(jnp.zeros((), dtype)).q.shape[-1]
    noise = lambda k: jax.vmap(lambda key: standard_noise(key, k + 1, dtype, joints))(keys)
    z_shape = one_leg(jax.eval_shape(noise, 0)) if noisy else ()  # () is never read
    fixed, state_rows = rows_of(per_leg), rows_of(state)
    carry = {n: 1 + len(fixed) + n for n in range(len(state_rows))}  # the new state over the old
    run, (state_shape, row_shape) = row_map(one, jax.ShapeDtypeStruct((), jnp.int32), one_leg(per_leg),
                                            one_leg(state), z_shape, block=block, interpret=interpret,
                                            max_ops=max_ops, backend=backend, in_place=carry, budget=budget)

    def step(rows, k):  # the state stays in the kernels' layout, a (legs,) row per element, from step to step
        out = run([jnp.full((legs,), k, jnp.int32)] + fixed + rows + (rows_of(noise(k)) if noisy else []))
        return out[:len(rows)], out[len(rows):]
    steps = k0 + jnp.arange(config.n_steps)
    if interpret and not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((state, k0, p_true, keys))):
        # called outside jit in the interpreter (CPU tests): step by step, each kernel compiled once on its own
        logs = []
        for k in steps:
            state_rows, row = step(state_rows, k)
            logs.append(row)
        log_rows = [jnp.stack(column) for column in zip(*logs)]
    else:
        state_rows, log_rows = jax.lax.scan(step, state_rows, steps)
    rows = tree_of(log_rows, row_shape, (config.n_steps, legs))
    return tree_of(state_rows, state_shape, (legs,)), jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rows)
