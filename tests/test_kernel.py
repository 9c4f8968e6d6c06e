"""leg_map (one-leg functions evaluated element by element over legs) against jax.vmap of the same function."""

import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import _kernel, montecarlo
from helpers import documentation


def _assert_trees_close(a, b, rtol, atol=0.0):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=rtol, atol=atol)


def _with_covariances(state):
    """A loop state with each square root S of a covariance (legs, n, n) replaced by P = S S^T: a CPU's vmapped loop
    keeps Potter's full root, the kernels Carlson's triangular one, of the same P."""
    def covariance(x):
        return x._replace(sqrt_cov=jnp.einsum("...ij,...kj->...ik", x.sqrt_cov, x.sqrt_cov)) if hasattr(
            x, "sqrt_cov") else x
    return jax.tree.map(covariance, state, is_leaf=lambda x: hasattr(x, "sqrt_cov"))


def _mixed(m, v, k):
    """Products, reductions, a gather, a cond, transposes and a scan with xs and ys: what the leg's code uses."""
    w = m @ v + jnp.sum(m * m.T, axis=0) + jnp.diagonal(m)
    w = jnp.where(w > 0.5, jnp.sin(w), w ** 2) / (1.0 + jnp.abs(w))
    w = jax.lax.cond(k > 2, lambda x: x * 2.0, lambda x: -x, w)
    pad = jnp.pad(v[:2], (1, 0)) + jnp.concatenate([v[1:], v[:1]])

    def body(c, x):
        c = c * 0.5 + x * w[0] + jnp.tanh(c)
        return c, c.sum() + x

    c, ys = jax.lax.scan(body, pad, jnp.arange(4, dtype=v.dtype) * k.astype(v.dtype))
    return {"w": w, "c": c, "ys": ys, "flag": jnp.all(jnp.isfinite(c)), "k": k + 1, "eye": jnp.eye(3, dtype=v.dtype) @ v}


def _mixed_args(legs, dtype):
    key = jax.random.key(0)
    return (jax.random.normal(key, (legs, 3, 3), dtype),
            jax.random.normal(jax.random.fold_in(key, 1), (legs, 3), dtype), jnp.arange(legs, dtype=jnp.int32))


def test_rows_of_and_tree_of_invert_each_other_with_bools_empty_leaves_and_a_steps_axis():
    from jaxleg._kernel._leg_map import one_leg, rows_of, tree_of
    tree = {"m": jnp.arange(24.0).reshape(4, 2, 3), "flag": jnp.array([True, False, True, True]),
            "none": jnp.zeros((4, 0)), "k": jnp.arange(4, dtype=jnp.int32)}
    rows = rows_of(tree)
    assert len(rows) == 6 + 1 + 0 + 1 and all(r.shape == (4,) for r in rows)
    assert rows[0].dtype == jnp.int32  # leaves in the pytree's order (flag, k, m, none); a bool as int32
    np.testing.assert_array_equal(rows[3], tree["m"][:, 0, 1])  # C order within a leaf
    back = tree_of(rows, one_leg(tree), (4,))
    _assert_trees_close(back, tree, rtol=0)
    stacked = tree_of([jnp.stack([r, r]) for r in rows], one_leg(tree), (2, 4))  # as a scan stacks them
    assert stacked["m"].shape == (2, 4, 2, 3) and stacked["none"].shape == (2, 4, 0)
    np.testing.assert_array_equal(stacked["flag"][1], tree["flag"])


@pytest.mark.parametrize("backend", ["xla", "pallas"])
def test_leg_map_equals_vmap_on_every_primitive_the_leg_uses(backend):
    args = _mixed_args(8, jnp.float64)
    expected = jax.vmap(_mixed)(*args)
    got = _kernel.leg_map(_mixed, *args, backend=backend, block=4, interpret=True)
    _assert_trees_close(got, expected, rtol=1e-12, atol=1e-14)


def test_leg_map_in_float32_keeps_dtypes_and_values():
    args = _mixed_args(8, jnp.float32)
    got = _kernel.leg_map(_mixed, *args, backend="xla")
    _assert_trees_close(got, jax.vmap(_mixed)(*args), rtol=2e-5, atol=1e-6)


def test_scan_operands_are_split_without_num_consts():
    # JAX versions differ in how a scan's params count its operands: num_consts and num_carry (0.10),
    # num_carry alone, or the operand groups ft_in (0.11; here as tuples of one None per operand)
    m, v, k = (x[0] for x in _mixed_args(1, jnp.float64))
    closed = jax.make_jaxpr(_mixed)(m, v, k)
    scans = [e for e in closed.jaxpr.eqns if e.primitive.name == "scan"]
    assert scans
    for eqn in scans:
        ins = [np.empty(x.aval.shape, object) for x in eqn.invars]
        n_consts, n_carry = eqn.params["num_consts"], eqn.params["num_carry"]
        body = eqn.params["jaxpr"].jaxpr
        without = {key: value for key, value in eqn.params.items() if key not in ("num_consts", "num_carry")}
        trees = tuple((None,) * n if n else None for n in (n_consts, n_carry, len(ins) - n_consts - n_carry))
        assert _kernel._compat.scan_layout({**without, "num_carry": n_carry}, ins, body) == (n_consts, n_carry)
        assert _kernel._compat.scan_layout({**without, "ft_in": trees}, ins, body) == (n_consts, n_carry)
        with pytest.raises(NotImplementedError, match=f"a scan with {len(ins)} operands and parameters"):
            _kernel._compat.scan_layout(without, ins, body)


def _kernels(fn, *args, **kwargs) -> int:
    jaxpr = jax.make_jaxpr(lambda *a: _kernel.leg_map(fn, *a, **kwargs))(*args).jaxpr
    return sum(eqn.primitive.name == "pallas_call" for eqn in jaxpr.eqns)


@pytest.mark.parametrize("max_ops", [1, 10, 40])
def test_a_program_cut_into_several_kernels_equals_vmap(max_ops):
    # Bools, loop carries and gathered values cross the cuts; "three" depends on no input (no kernel makes it).
    def fn(m, v, k):
        out = _mixed(m, v, k)
        return {**out, "three": jnp.full(2, 3.0, v.dtype), "positive": out["c"] > 0}

    args = _mixed_args(8, jnp.float64)
    got = _kernel.leg_map(fn, *args, backend="pallas", block=4, interpret=True, max_ops=max_ops)
    _assert_trees_close(got, jax.vmap(fn)(*args), rtol=1e-12, atol=1e-14)
    assert _kernels(fn, *args, backend="pallas", block=4, interpret=True, max_ops=max_ops) > 1
    assert _kernels(fn, *args, backend="pallas", block=4, interpret=True, max_ops=10**6) == 1


def test_the_values_crossing_a_cut_travel_as_one_array_a_kernel_and_dtype():
    """Floats and bools made in one kernel and read in the next: between them one (values, legs) array of
    each dtype (bools as int32), not an operand a value; the program's input and output stay (legs,) rows."""
    def fn(x):
        pairs = []
        for i in range(1, 41):
            y = x * float(i) + 1.0
            pairs.append((y, y > 2.0))
        total = x
        for y, on in pairs:
            total = total + jnp.where(on, y, 0.0)
        return total

    x = jnp.linspace(-1.0, 1.0, 8, dtype=jnp.float64)
    run = lambda x: _kernel.leg_map(fn, x, backend="pallas", block=4, interpret=True, max_ops=150)
    np.testing.assert_allclose(run(x), jax.vmap(fn)(x), rtol=1e-14)
    first, second = [e for e in jax.make_jaxpr(run)(x).jaxpr.eqns if e.primitive.name == "pallas_call"]
    assert [(v.aval.ndim, v.aval.shape[-1], v.aval.dtype.name) for v in first.outvars] == [
        (2, 8, "float64"), (2, 8, "int32")] and min(v.aval.shape[0] for v in first.outvars) >= 20
    assert [v.aval.shape for v in first.invars] == [(8,)] and [v.aval.shape for v in second.outvars] == [(8,)]
    assert {v.aval.shape for v in second.invars if v.aval.ndim == 2} == {v.aval.shape for v in first.outvars}
    lowered = jax.jit(lambda x: _kernel.leg_map(fn, x, block=4, max_ops=150)).trace(x).lower(
        lowering_platforms=("cuda",)).as_text()  # Triton takes the (values, legs) blocks: no GPU needed
    assert lowered.count("xla.gpu.triton") == 2


def test_an_input_only_a_loop_carry_no_output_needs_takes_is_no_kernels_operand():
    """y is a carry of the scan that no output needs: JAX's dead-code pass drops it before the cuts."""
    def fn(x, y):
        (a, _), _ = jax.lax.scan(lambda c, _: ((jnp.sin(c[0]) * 2.0, c[1] * 3.0), None), (x, y), None, length=3)
        return a

    x = jnp.linspace(-1.0, 1.0, 8, dtype=jnp.float64)
    run = lambda x, y: _kernel.leg_map(fn, x, y, backend="pallas", block=4, interpret=True)
    np.testing.assert_allclose(run(x, 2 * x), jax.vmap(fn)(x, 2 * x), rtol=1e-14)
    [kernel] = [e for e in jax.make_jaxpr(run)(x, 2 * x).jaxpr.eqns if e.primitive.name == "pallas_call"]
    assert len(kernel.invars) == 1


def test_a_carry_row_is_overwritten_only_where_its_block_is_loaded_before_the_new_one_is_stored():
    """_overwritable: with a run of one equation, d (made after a's first use) may overwrite a's array; c
    (made before b's first use) may not: each program would store c's block over b's before loading it."""
    from jaxleg._kernel._pallas import _overwritable
    jaxpr = jax.make_jaxpr(lambda a, b: (a * 2.0, b + 1.0))(1.0, 1.0).jaxpr
    (a, b), (c, d) = jaxpr.invars, jaxpr.outvars
    assert _overwritable(jaxpr.eqns, {c: b, d: a}, segment=1) == {d: a}
    assert _overwritable(jaxpr.eqns, {c: b, d: a}, segment=2) == {c: b, d: a}


def test_the_loops_state_is_updated_in_place_by_the_kernel_that_last_reads_it():
    """rollout_legs: most of the state's rows are written over their old arrays (a scan carry XLA need not
    copy), the lowering for CUDA says so; the results are the vmapped loop's
    (test_rollout_legs_in_the_interpreter_*)."""
    def kernels(jaxpr):
        for eqn in jaxpr.eqns:
            yield from [eqn] if eqn.primitive.name == "pallas_call" else ()
            yield from (k for p in eqn.params.values() if hasattr(p, "jaxpr") for k in kernels(p.jaxpr))

    config = jaxleg.LoopConfig(n_steps=2)
    p_nom, settings = jaxleg.LegParams.default(), jaxleg.LoopSettings.default()
    p_true = jaxleg.perturb(jax.random.key(1), p_nom, 8)
    reference = jaxleg.default_multisine()
    key = jax.random.key(0)
    state = jax.vmap(lambda p: jaxleg.initial_state(config, p, p_nom, reference, settings, key))(p_true)
    run = lambda st: _kernel.rollout_legs(config, p_true, p_nom, reference, settings, st, 0, block=4)
    aliased = sum(len(e.params["input_output_aliases"]) for e in kernels(jax.make_jaxpr(run)(state).jaxpr))
    assert aliased > len(_kernel._leg_map.rows_of(state)) // 2
    lowered = jax.jit(run).trace(state).lower(lowering_platforms=("cuda",)).as_text()
    assert lowered.count("output_operand_alias") >= aliased


def test_forward_mode_derivatives_run_in_the_kernels():
    """jacfwd sums tangents with add_any (the "filtered" mode's regressors are jacfwd's)."""
    fn = lambda x: jax.jacfwd(lambda y: jnp.sin(y) * y)(x)
    x = jnp.linspace(-1.0, 1.0, 8, dtype=jnp.float64)
    assert "add_any" in str(jax.make_jaxpr(fn)(x[0]))
    got = _kernel.leg_map(fn, x, backend="pallas", block=4, interpret=True)
    np.testing.assert_allclose(got, jnp.cos(x) * x + jnp.sin(x), rtol=1e-14)


def test_cuts_keep_runs_within_max_ops_and_cut_where_fewest_values_are_live():
    def fn(x):
        for _ in range(6):  # a chain: one value live after each step
            x = x * 2.0
        ys = [x + float(i) for i in range(6)]  # a fan-out: x and the ys live
        total = ys[0]
        for y in ys[1:]:
            total = total + y
        return total

    jaxpr = jax.make_jaxpr(fn)(1.0).jaxpr
    assert len(jaxpr.eqns) == 17
    cuts = _kernel._partition.cuts(jaxpr.eqns, jaxpr.outvars, set(), max_ops=10)
    assert cuts[0] == 0 and cuts[-1] == 17 and all(a < b for a, b in zip(cuts, cuts[1:]))
    assert all(b - a <= 10 for a, b in zip(cuts, cuts[1:]))
    assert cuts[1] == 6  # the end of the chain, not the 10th equation, inside the fan-out

    loop = jax.make_jaxpr(lambda x: jax.lax.fori_loop(0, 3, lambda i, c: fn(c), x) + 1.0)(1.0).jaxpr
    assert _kernel._partition.cuts(loop.eqns, loop.outvars, set(), max_ops=5) == list(range(len(loop.eqns) + 1))


def test_a_kernel_loads_each_input_near_its_first_use_and_stores_each_output_once_made():
    """200 inputs summed in turn: a kernel that loaded them all at its start would hold 200 registers."""
    from jaxleg._kernel._pallas import SEGMENT

    def fn(x):
        total, outs = x[0], []
        for i in range(1, x.shape[0]):
            total = total * x[i] + 1.0
            outs.append(total)
        return jnp.stack(outs)

    x = jnp.linspace(0.5, 1.5, 8 * 200, dtype=jnp.float64).reshape(8, 200)
    run = lambda x: _kernel.leg_map(fn, x, backend="pallas", block=4, interpret=True, max_ops=10**6)
    np.testing.assert_allclose(run(x), jax.vmap(fn)(x), rtol=1e-14)
    [kernel] = [e.params["jaxpr"] for e in jax.make_jaxpr(run)(x).jaxpr.eqns if e.primitive.name == "pallas_call"]
    names = [e.primitive.name for e in kernel.eqns]
    first_store = names.index("swap")
    assert names[:first_store].count("get") <= 2 * SEGMENT  # the loads of the first segments only
    assert names[first_store:].count("get") > 100 and names.count("swap") == 199


def _lowered_for_cuda(fn, x) -> str:
    """The text of leg_map(fn) over x lowered for CUDA: no GPU needed, Triton's kernels are lowered on the host."""
    return jax.jit(lambda x: _kernel.leg_map(fn, x, block=4)).trace(x).lower(lowering_platforms=("cuda",)).as_text()


def test_the_kernels_lower_to_triton_where_jaxs_default_would_be_mosaic_gpu():
    """Lowered for CUDA on this CPU with JAX's Mosaic GPU switch on (jax 0.10's default): still Triton's kernels."""
    from jax._src import config
    if jax.__version__.startswith("0.10.") and "JAX_PALLAS_USE_MOSAIC_GPU" not in os.environ:
        assert config.jax_pallas_use_mosaic_gpu.value
    with config.jax_pallas_use_mosaic_gpu(True):
        text = _lowered_for_cuda(jnp.sin, jnp.ones((8,)))
    assert text.count("xla.gpu.triton") == 1


# In a fresh process: the sha256 of a lowering and the modules searched for during it (a sys.meta_path finder
# that records each name and finds nothing), with MLIR's search remembered or left to itself.
_LOWER_FOR_CUDA = """
import hashlib, sys, jax, jax.numpy as jnp
from jaxleg import _kernel
from jaxleg._kernel import _pallas
if sys.argv[1] == "searched":
    _pallas.remember_no_tt_module = lambda: None
names = set()
class Searches:
    def find_spec(self, name, path=None, target=None):
        names.add(name)
x = jnp.ones((8,))
traced = jax.jit(lambda x: _kernel.leg_map(lambda v: jnp.sqrt(jnp.sin(v) ** 2 + 1.0), x, block=4)).trace(x)
sys.meta_path.insert(0, Searches())
text = traced.lower(lowering_platforms=("cuda",)).as_text()
print(hashlib.sha256(text.encode()).hexdigest(), *sorted(names))
"""


def test_the_lowering_searches_no_more_for_a_tt_dialect_module_and_is_the_same():
    """jaxlib has no module for Triton's "tt" dialect; MLIR searches for the three that benchmarks/README.md names
    at every Triton value (the third's parent, jax.jaxlib, is missing too), unless leg_map remembers the search."""
    run = lambda mode: subprocess.run([sys.executable, "-c", _LOWER_FOR_CUDA, mode], capture_output=True, text=True,
                                      check=True).stdout.split()
    searched, remembered = run("searched"), run("remembered")
    no_more = set(searched[1:]) - set(remembered[1:])
    assert no_more == {"jaxlib.mlir.dialects.tt", "jaxlib.mosaic.python.tt", "jax.jaxlib"}
    assert remembered[0] == searched[0]


def test_leg_map_refuses_what_it_cannot_evaluate():
    x = jnp.ones((4, 3))
    with pytest.raises(NotImplementedError, match="cumsum"):
        _kernel.leg_map(jnp.cumsum, x, backend="xla")
    with pytest.raises(ValueError, match="max_ops = 0; expected a positive integer"):
        _kernel.leg_map(jnp.sin, x, backend="xla", max_ops=0)
    with pytest.raises(ValueError, match="backend = 'cuda'"):
        _kernel.leg_map(jnp.sin, x, backend="cuda")
    with pytest.raises(ValueError, match="multiple of block"):
        _kernel.leg_map(jnp.sin, x, backend="pallas", block=3, interpret=True)
    with pytest.raises(ValueError, match="legs axis"):
        _kernel.leg_map(jnp.add, x, jnp.ones((5, 3)), backend="xla")
    one = jax.ShapeDtypeStruct((3,), jnp.float32)
    with pytest.raises(ValueError, match=r"in_place = \{3: 0, ...\}; expected output rows \(of 3\)"):
        _kernel._leg_map.row_map(jnp.sin, one, in_place={3: 0})
    with pytest.raises(ValueError, match="of the same dtype"):
        _kernel._leg_map.row_map(lambda x: x > 0, one, in_place={0: 0})


def _mc_config(**overrides):
    values = dict(legs=8, spread=0.2, tol=0.05, chunk=8, seed=0, mass_spread=0.1, hold=10)
    values.update(overrides)
    return montecarlo.MonteCarloConfig.make(values.pop("loop", jaxleg.LoopConfig(n_steps=20)), **values)


REALISTIC = dict(q_noise=1e-4, qd_noise=1e-3, effects=jaxleg.PlantEffects.none(damping=0.05, friction=0.1,
                                                                                 sensor_bias=0.05))


@pytest.mark.parametrize("scenario", ["ideal", "realistic"])
def test_monte_carlo_with_the_pallas_kernel_equals_the_vmapped_run(scenario, tmp_path):
    """The realistic scenario's values (noise, velocity-difference acceleration, plant effects, mass and inertia
    spread) by hand: the kernels see the same noise draws as the vmapped loop (kernels that drew none, or others,
    would differ from it far beyond 1e-8: 1e-3 rad/s of velocity noise enters every regression pair). The kernels
    keep Carlson's triangular root and a CPU's loop Potter's: rounding apart, which the errors of a converged
    estimate (4e-5 of the parameters in the ideal scenario) carry at 2e-9 of their size."""
    realistic = scenario == "realistic"
    settings = jaxleg.LoopSettings.default(p0=1e6, **(REALISTIC if realistic else {}))
    extra = dict(loop=jaxleg.LoopConfig(n_steps=20, accel="difference"), inertia_spread=0.2) if realistic else {}
    p_nom, ref = jaxleg.LegParams.default(), jaxleg.default_multisine()
    xla, _ = montecarlo.run_monte_carlo(_mc_config(**extra), p_nom, ref, settings, tmp_path / "xla", progress=False)
    kernel, _ = montecarlo.run_monte_carlo(_mc_config(kernel="pallas", **extra), p_nom, ref, settings,
                                             tmp_path / "pallas", progress=False)
    for field in montecarlo.LegStats._fields:
        np.testing.assert_allclose(getattr(kernel, field), getattr(xla, field), rtol=1e-8, atol=1e-14, err_msg=field)


def _pallas_calls(jaxpr) -> int:
    """pallas_call equations in jaxpr and the jaxprs inside it (a scan's body)."""
    inner = [v.jaxpr for e in jaxpr.eqns for v in e.params.values() if hasattr(v, "jaxpr") and hasattr(v, "consts")]
    return sum(e.primitive.name == "pallas_call" for e in jaxpr.eqns) + sum(map(_pallas_calls, inner))


def test_the_papers_strategy_runs_as_four_kernels_a_control_step():
    """The count docs/monte-carlo.md and benchmarks/throughput.py state: "com" with rls-sqrt, 1 000 operations
    a kernel at most."""
    config, settings = jaxleg.LoopConfig(n_steps=1), jaxleg.LoopSettings.default(p0=1e6)
    p_nom, ref = jaxleg.LegParams.default(), jaxleg.default_multisine()
    legs = jaxleg.perturb(jax.random.key(1), p_nom, 2)
    state = jax.vmap(lambda p: jaxleg.initial_state(config, p, p_nom, ref, settings, jax.random.key(0)))(legs)
    jaxpr = jax.make_jaxpr(lambda st: jaxleg.kernels.rollout_legs(config, legs, p_nom, ref, settings, st, 0, block=2,
                                                          interpret=True))(state).jaxpr
    assert _pallas_calls(jaxpr) == 4
    # the loop carries the kernels' rows: between two steps' kernels only the step index is made (CHANGELOG)
    body = next(e for e in jaxpr.eqns if e.primitive.name == "scan").params["jaxpr"].jaxpr
    glue = [e.primitive.name for e in body.eqns if e.primitive.name != "pallas_call"]
    assert set(glue) <= {"convert_element_type", "broadcast_in_dim"} and len(glue) <= 2, glue


# the strategies beside the realistic scenario's: (LoopConfig fields, LoopSettings fields)
STRATEGIES = {"filtered": (dict(accel="filtered"), dict(q_noise=1e-4, qd_noise=1e-3)),
              "payload": (dict(), dict(payload_mass=0.3, payload_time=0.05)),
              "composite": (dict(controller="slotine-li", estimator="composite"), dict(q_noise=1e-4)),
              "slotine-li": (dict(controller="slotine-li", estimator="slotine-li"), dict(p0=0.5, q_noise=1e-4)),
              # plain RLS at p0 = 1e6 amplifies the kernels' other summation order to 2e-9 relative
              "rls": (dict(estimator="rls", accel="difference"), dict(p0=1e3, q_noise=1e-4, qd_noise=1e-3)),
              "gradient": (dict(estimator="gradient"), dict(p0=1.0, q_noise=1e-4))}


def _assert_kernels_equal_the_vmapped_segment(loop: dict, fields: dict, n_steps: int, backend: str = "pallas",
                                              eager: bool = False):
    """rollout_legs against ``rollout_segment`` vmapped over the same 2 legs and keys; eager evaluates op by op."""
    config = jaxleg.LoopConfig(n_steps=n_steps, **loop)
    settings = jaxleg.LoopSettings.default(**{"p0": 1e6, **fields})
    p_nom, ref = jaxleg.LegParams.default(), jaxleg.default_multisine()
    legs = jaxleg.perturb(jax.random.key(1), p_nom, 2)
    keys = jax.random.split(jax.random.key(2), 2)
    state = jax.vmap(lambda p, key: jaxleg.initial_state(config, p, p_nom, ref, settings, key))(legs, keys)
    want_state, want = jax.vmap(lambda p, key, st: jaxleg.rollout_segment(config, p, p_nom, ref, settings, key, st, 0)
                                )(legs, keys, state)
    setup = jaxleg.make_setup(config, p_nom)  # made before: jax.disable_jit cannot run rollout_legs' compiled one
    with jax.disable_jit(eager):
        got_state, got = jaxleg.kernels.rollout_legs(config, legs, setup, ref, settings, state, 0, keys=keys, block=2,
                                             interpret=True, backend=backend)
    _assert_trees_close(_with_covariances(got_state), _with_covariances(want_state), rtol=1e-9, atol=1e-12)
    for field in ("q", "q_ref", "theta_hat", "rel_error", "physical", "diverged"):
        np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=1e-9, atol=1e-12, err_msg=field)
    assert not np.any(want.diverged) and np.abs(np.asarray(want.theta_hat[:, -1] - want.theta_hat[:, 0])).min() > 0
    n = setup.model.basis.shape[1]
    np.testing.assert_allclose(got.rel_error, jaxleg.relative_error(setup.truth.projector, got.theta_hat[..., :n],
                                                                    got.theta_true[..., :n]), rtol=1e-9, atol=1e-15)


@pytest.mark.slow
@pytest.mark.parametrize("strategy", list(STRATEGIES))
def test_rollout_legs_in_the_interpreter_equals_the_vmapped_segment(strategy):
    """Each strategy's kernels against the vmapped loop, 10 steps."""
    _assert_kernels_equal_the_vmapped_segment(*STRATEGIES[strategy], n_steps=10)


# Two strategies whose control step XLA's CPU compiler cannot compile within this 24 GB machine (rls-physical's
# kernels hold 19 856 equations; compiled, in Pallas' interpreter or not, it passed 20 GB): evaluated op by op.
EAGER = {"rls-physical": (dict(params="inertial", estimator="rls-physical", accel="difference"),
                          dict(q_noise=1e-4, qd_noise=1e-3)),
         "friction-columns": (dict(friction_columns=True), dict(q_noise=1e-4))}


@pytest.mark.parametrize("strategy", list(EAGER))
def test_the_largest_programs_op_by_op_equal_the_vmapped_segment(strategy):
    """The kernels' element-by-element program (leg_map's "xla" backend), 2 steps."""
    _assert_kernels_equal_the_vmapped_segment(*EAGER[strategy], n_steps=2, backend="xla", eager=True)


@pytest.mark.slow
@pytest.mark.parametrize("strategy", list(EAGER))
def test_the_largest_programs_in_the_interpreter_op_by_op_equal_the_vmapped_segment(strategy):
    """The same in Pallas' interpreter, cut into kernels: 2 steps."""
    _assert_kernels_equal_the_vmapped_segment(*EAGER[strategy], n_steps=2, eager=True)


def _noisy_batch():
    """(p_true, p_nom, reference, settings with noise, state, k0) of two legs, for rollout_legs."""
    p_nom, ref = jaxleg.LegParams.default(), jaxleg.default_multisine()
    settings, config = jaxleg.LoopSettings.default(q_noise=1e-4), jaxleg.LoopConfig(n_steps=1)
    legs = jaxleg.perturb(jax.random.key(0), p_nom, 2)
    state = jax.vmap(lambda p: jaxleg.initial_state(config, p, p_nom, ref, settings, jax.random.key(0)))(legs)
    return legs, p_nom, ref, settings, state, 0


def test_pallas_kernel_refuses_the_mjx_plant_and_noise_without_keys(tmp_path):
    p_nom, ref = jaxleg.LegParams.default(), jaxleg.default_multisine()
    with pytest.raises(ValueError, match="keys = None with settings.sensor.q_noise"):
        jaxleg.kernels.rollout_legs(jaxleg.LoopConfig(n_steps=1), *_noisy_batch(), block=2, interpret=True)
    with pytest.raises(ValueError, match="MonteCarloConfig.kernel = 'pallas' with loop.plant = 'mjx'"):
        _mc_config(kernel="pallas", loop=jaxleg.LoopConfig(plant="mjx")).validate()
    with pytest.raises(ValueError, match="MonteCarloConfig.kernel = 'triton'"):
        _mc_config(kernel="triton").validate()
    with pytest.raises(ValueError, match="MonteCarloConfig.block = 6"):
        montecarlo.run_monte_carlo(_mc_config(kernel="pallas", legs=6, chunk=6), p_nom, ref,
                                     jaxleg.LoopSettings.default(), tmp_path / "block", progress=False)
    assert not (tmp_path / "block").exists()  # refused before its folder pins a configuration


def test_auto_kernel_is_pallas_only_where_it_applies_and_says_why(monkeypatch):
    p64, ref, settings = jaxleg.LegParams.default(), jaxleg.default_multisine(), jaxleg.LoopSettings.default()
    p32 = jax.tree.map(lambda x: x.astype(jnp.float32), p64)
    auto = _mc_config(legs=256, chunk=256)
    assert auto.execution.kernel == "auto"
    kernel, reason = jaxleg.montecarlo.kernel_choice(auto, p32, ref, settings)
    assert kernel == "xla" and reason == f"the Pallas kernels run on GPUs, this is {jax.default_backend()}"
    assert jaxleg.montecarlo.kernel_choice(auto.replace(kernel="pallas"), p32, ref, settings) == ("pallas", "")
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")  # what it would choose there
    assert jaxleg.montecarlo.kernel_choice(auto, p32, ref, settings, devices=1) == ("pallas", "")
    assert jaxleg.montecarlo.kernel_choice(auto, p32, ref, settings, devices=2) == ("pallas", "")  # 128 legs a device
    assert jaxleg.montecarlo.kernel_choice(auto, p64, ref, settings, devices=1) == (
        "xla", "float64: the kernels are measured in float32 only")
    assert jaxleg.montecarlo.kernel_choice(auto.replace(loop=jaxleg.LoopConfig(plant="mjx")), p32, ref, settings) == (
        "xla", "loop.plant = 'mjx': the kernels evaluate jaxleg's own plant")
    assert jaxleg.montecarlo.kernel_choice(auto.replace(block=96, chunk=192), p32, ref, settings) == (
        "xla", "96 legs per device: the kernels need a multiple of 128 or a power of 2")


def test_a_robot_s_step_over_the_kernels_budget_runs_vmapped_and_says_why(monkeypatch):
    """The budget is checked on the traced step, before anything compiles: a robot's control step of more
    operations on leg vectors runs on the vmapped loop, its count in the reason."""
    from test_robot import _model
    robot, _ = _model("branched")
    p32, ref = robot.params(jnp.float32), jaxleg.robot.default_excitation(robot, dtype=jnp.float32)
    settings = jaxleg.LoopSettings.default(jnp.float32, joints=robot.nv, q_noise=1e-4)
    auto = _mc_config(legs=256, chunk=256, loop=jaxleg.LoopConfig(params="base"))
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(_kernel, "KERNEL_BUDGET", 1000)
    kernel, reason = montecarlo.kernel_choice(auto, p32, ref, settings, devices=1)
    assert kernel == "xla" and re.fullmatch(r"the robot 'branched''s control step is (\d+) operations on leg vectors, "
                                            r"over the kernels' budget of 1000: .*the vmapped loop runs it", reason)
    assert int(re.search(r"is (\d+) operations", reason).group(1)) > 1000
    monkeypatch.setattr(_kernel, "KERNEL_BUDGET", 10**6)
    assert montecarlo.kernel_choice(auto, p32, ref, settings, devices=1) == ("pallas", "")
    with pytest.raises(_kernel.OverBudget, match="operations on leg vectors, over the kernels' budget of 3"):
        _kernel.leg_map(lambda x: jnp.sin(x) * x + 1.0, jnp.ones((4, 2)), block=4, interpret=True, budget=3)


@pytest.mark.slow  # minutes: the robot's kernels compiled one by one (ur5 55 of them, panda more)
@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_a_robot_s_kernels_in_the_interpreter_equal_the_vmapped_segment(name):
    """The Pallas kernels of a robot's control step (base parameters, noise, the difference acceleration) in
    Pallas' interpreter against the vmapped loop, 2 steps, 2 arms, float64."""
    from test_robot import _model
    robot, _ = _model(name)
    config = jaxleg.LoopConfig(params="base", n_steps=2).validate()
    settings = jaxleg.LoopSettings.default(jnp.float64, joints=robot.nv, p0=1e4, q_noise=1e-4, qd_noise=1e-3)
    p_nom, ref = robot.params(jnp.float64), jaxleg.robot.default_excitation(robot, dtype=jnp.float64)
    arms, keys = jaxleg.perturb(jax.random.key(1), p_nom, 2), jax.random.split(jax.random.key(2), 2)
    state = jax.vmap(lambda p, key: jaxleg.initial_state(config, p, p_nom, ref, settings, key))(arms, keys)
    want_state, want = jax.vmap(lambda p, key, st: jaxleg.rollout_segment(config, p, p_nom, ref, settings, key, st, 0)
                                )(arms, keys, state)
    setup = jaxleg.make_setup(config, p_nom)
    got_state, got = jaxleg.kernels.rollout_legs(config, arms, setup, ref, settings, state, 0, keys=keys, block=2,
                                                 interpret=True)
    _assert_trees_close(_with_covariances(got_state), _with_covariances(want_state), rtol=1e-9, atol=1e-12)
    for field in ("q", "theta_hat", "rel_error", "diverged"):
        np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=1e-9, atol=1e-12, err_msg=field)
    assert np.abs(np.asarray(want.theta_hat[:, -1] - want.theta_hat[:, 0])).max() > 0  # the estimate moved


def test_tested_jax_range_is_inclusive_and_ordered_by_release(monkeypatch):
    first, last = _kernel.TESTED_JAX
    assert _kernel.jax_tested(first) and _kernel.jax_tested(last) and _kernel.jax_tested()  # this JAX is tested
    monkeypatch.setattr(_kernel._compat, "TESTED_JAX", ("0.10.2", "0.11.2"))
    assert _kernel.jax_tested("0.11.0") and _kernel.jax_tested("0.10.10")  # by release: as text "0.10.10" < "0.10.2"
    assert _kernel.jax_tested("0.11.2.dev20261201")
    for outside in ("0.9.2", "0.10.1", "0.11.3", "0.12.0", "1.0.0"):
        assert not _kernel.jax_tested(outside), outside
    assert f"it is tested on jax {first} to {last}" in documentation()


def test_on_an_untested_jax_a_kernel_that_cannot_trace_falls_back_to_the_vmapped_loop(tmp_path, monkeypatch):
    settings = jaxleg.LoopSettings.default(p0=1e6)
    p_nom, ref = jaxleg.LegParams.default(), jaxleg.default_multisine()
    assert _kernel.fallback_reason(lambda: 1 / 0) is None  # this JAX is tested: nothing is probed
    monkeypatch.setattr(_kernel._compat, "TESTED_JAX", ("0.0.1", "0.0.2"))
    assert _kernel.fallback_reason(lambda: None) is None  # untested, but it traces
    monkeypatch.delitem(_kernel._shape_ops.OPS, "dot_general")  # as if a release renamed the primitive
    with pytest.warns(RuntimeWarning, match=r"kernel = 'pallas' runs as 'xla'.*outside the releases leg_map was "
                      r"tested on \(0.0.1 to 0.0.2\).*NotImplementedError: leg_map: primitive 'dot_general'"):
        kernel, _ = montecarlo.run_monte_carlo(_mc_config(kernel="pallas"), p_nom, ref, settings,
                                                 tmp_path / "pallas", progress=False)
    assert '"kernel": "xla"' in (tmp_path / "pallas" / "config.json").read_text()  # the loop that ran is recorded
    xla, _ = montecarlo.run_monte_carlo(_mc_config(), p_nom, ref, settings, tmp_path / "xla", progress=False)
    for field in montecarlo.LegStats._fields:
        np.testing.assert_array_equal(getattr(kernel, field), getattr(xla, field), err_msg=field)
    with pytest.raises(ValueError, match="keys = None"):  # the caller's error is still an error, not a fallback
        _kernel.fallback_reason(lambda: jaxleg.kernels.rollout_legs(jaxleg.LoopConfig(n_steps=1), *_noisy_batch()))


def test_constants_folded_in_numpy_are_xlas_bit_for_bit():
    """The interpreter's numpy folding (_interpreter._fold) against the primitive run by XLA on the same constants:
    every pair of edge and ordinary values, float32, float64 and int32."""
    from jaxleg._kernel import _interpreter
    floats = [0.0, -0.0, 1.0, -2.5, 3.0, 1e-30, 1e30, 7.1e-39, np.inf, -np.inf, np.nan]
    values = {np.float32: floats, np.float64: floats + [1e-310], np.int32: [0, 1, -3, 7, 2**31 - 1]}
    unary = {"neg", "abs", "sqrt", "not", "is_finite", "stop_gradient"}
    folded = 0
    for dtype, xs in values.items():
        xs = [dtype(x) for x in xs]
        for name in _interpreter._NUMPY:
            prim = getattr(jax.lax, f"{name}_p", None)
            if prim is None or (dtype == np.int32 and name in ("sqrt", "is_finite")):
                continue
            for args in ([(x,) for x in xs] if name in unary else [(x, y) for x in xs for y in xs]):
                if name in ("and", "or", "not") or (name == "div" and dtype == np.int32):
                    continue  # bitwise and integer division stay with XLA (_fold returns None)
                want = np.asarray(prim.bind(*[jnp.asarray(a) for a in args]))
                got = _interpreter._fold(name, args, {}, want.dtype)
                if got is None:  # a subnormal operand or result, or max / min of two signed zeros: left to XLA
                    continue
                folded += 1
                assert np.asarray(got).dtype == want.dtype, (name, args)
                assert np.array_equal(np.asarray(got), want, equal_nan=True), (name, args, got, want)
                assert np.signbit(np.asarray(got)) == np.signbit(want) or want != want, (name, args)
        for y in (0, 1, 2, 3, 5, -1, -2, 7):
            for x in xs:
                want = np.asarray(jax.lax.integer_pow(jnp.asarray(x), y)) if dtype != np.int32 or y >= 0 else None
                if want is None:
                    continue
                got = _interpreter._fold("integer_pow", (x,), {"y": y}, want.dtype)
                if got is None:
                    continue  # a subnormal operand or result: left to XLA
                assert np.array_equal(np.asarray(got), want, equal_nan=True), ("integer_pow", x, y, got, want)
    assert folded > 2000  # the ordinary values are folded, not all left to XLA
