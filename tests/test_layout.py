"""The code's shape, as the README's layout section states it: modules of at most 400 lines, the control step's
stages free of string tests, run_monte_carlo a short plan, sizes from jaxleg._dims, the namespace in layers."""

import ast
from pathlib import Path

import pytest

import jaxleg

PACKAGE = Path(jaxleg.__file__).parent
MODULES = sorted(PACKAGE.rglob("*.py"))
STAGES = ("command", "advance", "measure", "estimate", "settle", "record", "step_function")


def _functions(path: Path) -> dict:
    tree = ast.parse(path.read_text())
    return {node.name: node for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(PACKAGE)) for p in MODULES])
def test_no_module_is_over_400_lines(path):
    assert len(path.read_text().splitlines()) <= 400


def test_the_step_s_stages_hold_no_comparison_with_a_string():
    functions = _functions(PACKAGE / "_step.py")
    for name in STAGES:
        for node in ast.walk(functions[name]):
            if isinstance(node, ast.Compare):
                operands = [node.left, *node.comparators]
                assert not any(isinstance(x, ast.Constant) and isinstance(x.value, str) for x in operands), (
                    name, ast.unparse(node))


def test_a_string_comparison_is_found_where_there_is_one():
    """The check above can fail: the LoopConfig validation compares strings."""
    validate = _functions(PACKAGE / "_loop_config.py")["validate"]
    compares = [n for n in ast.walk(validate) if isinstance(n, ast.Compare)]
    assert any(isinstance(x, ast.Constant) and isinstance(x.value, str) for n in compares
               for x in [n.left, *n.comparators])


def test_run_monte_carlo_is_at_most_60_lines_and_the_kernel_path_drives_the_public_step():
    node = _functions(PACKAGE / "montecarlo" / "_run.py")["run_monte_carlo"]
    assert node.end_lineno - node.lineno + 1 <= 60
    loop = (PACKAGE / "_kernel" / "_loop.py").read_text()
    assert "_step.step_function(" in loop and "_closed_loop" not in loop


def test_the_leg_s_sizes_come_from_its_dims():
    from jaxleg import _dims, _inertia, _measurement, _regressors
    leg = _dims.LEG
    assert (leg.joints, leg.bodies, leg.params("com"), leg.params("inertial"), leg.friction_columns) == (
        4, 2, 5, 20, 12)
    assert (_inertia.N_INERTIAL, _regressors.N_COM, _measurement.FRICTION_COLUMNS) == (20, 5, 12)
    p = jaxleg.LegParams.default()
    assert jaxleg.inertial_parameters(p).shape == (leg.inertial,) and p.mass.shape == (leg.bodies,)
    assert jaxleg.Gains.default().kp.shape == (leg.joints,)
    with pytest.raises(ValueError, match="params = 'other'"):
        leg.params("other")


def test_the_namespace_is_in_layers():
    assert len(jaxleg.__all__) <= 120
    for layer in ("montecarlo", "study", "tuning", "identification", "kernels", "scenarios", "mjx", "types"):
        names = getattr(jaxleg, layer).__all__
        assert names and not set(names) & set(jaxleg.__all__), layer
    # any tree's dynamics under the names the leg's have at the top level (their signatures take the robot)
    shared = set(jaxleg.robot.__all__) & set(jaxleg.__all__)
    assert shared == {"bias_torque", "forward_dynamics", "gravity_torque", "inertial_regressor", "inverse_dynamics",
                      "kinetic_energy", "mass_matrix", "potential_energy", "random_states"}


def test_the_benchmarks_page_holds_the_current_results_only():
    """benchmarks/README.md at most 25 KB, the journal in HISTORY.md; no script named after an issue."""
    bench = PACKAGE.parent / "benchmarks"
    assert (bench / "README.md").stat().st_size <= 25_000
    assert (bench / "HISTORY.md").exists()
    assert not [p.name for p in bench.iterdir() if p.name.startswith("issue")]
