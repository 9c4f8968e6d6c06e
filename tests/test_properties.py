"""Property-based tests (hypothesis): any input is accepted, or refused with a clear error; never a traceback.

LegParams: any values either construct a leg that passes its own checks or raise ValueError naming the
field. The command line: any value of any option either gets through every check to the point where the
work would start, or exits with status 2 and one line naming the option.
"""

import re

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxleg
from jaxleg import cli

FIELDS = ("upper_length", "lower_length", "mass", "com", "inertia", "gravity")
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3),
                    st.integers(-10, 10), st.sampled_from([0.0, 1e-300, 1e300, -0.0, 1e38, 3.5e38]))


@st.composite
def _field_values(draw):
    p = jaxleg.LegParams.default()
    values = {k: np.asarray(getattr(p, k)) for k in FIELDS}
    name = draw(st.sampled_from(FIELDS))
    shape = draw(st.sampled_from([values[name].shape, (1,) + values[name].shape, (2,), ()]))
    flat = draw(st.lists(NUMBERS, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    values[name] = np.asarray(flat, float).reshape(shape) if shape else np.float64(flat[0])
    return name, values


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_field_values())
def test_leg_params_accept_or_refuse_naming_the_field(case):
    name, values = case
    try:
        p = jaxleg.LegParams(**values)
    except ValueError as error:
        assert f"LegParams.{name}" in str(error), str(error)
        assert len(str(error)) < 400
        return
    for field in FIELDS:  # what was accepted is finite and positive where it must be, as stored
        assert np.all(np.isfinite(np.asarray(getattr(p, field))))
    assert np.all(np.asarray(p.mass) > 0) and float(p.upper_length) > 0 and float(p.lower_length) > 0


def test_inertia_near_float_max_is_refused_naming_the_link():
    """Hypothesis' find: principal moments of tensors near 1e300 overflowed numpy's eigvalsh (LinAlgError)."""
    huge = np.diag([1e16, 1e150, 3.8e16])  # 1e300 is refused before: its square overflows
    odd = np.array([[2.3e25, 1e16, 1e15], [8e-231, 1e-306, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"LegParams.inertia\[0\] = \[\[1e\+16, 0, 0\], \[0, 1e\+150, 0\], .*"
                       r"\(link 0\) has principal moments \[1e\+16, 3.8e\+16, 1e\+150\]") as error:
        jaxleg.LegParams(**{**jaxleg.LegParams.default()._asdict(), "inertia": np.stack([huge, odd])})
    assert len(str(error.value)) < 250
    batch = jaxleg.perturb(jax.random.key(0), jaxleg.LegParams.default(), 3)
    inertia = np.array(batch.inertia)
    inertia[2, 1] = np.diag([1.0, 1.0, 3.0])
    with pytest.raises(ValueError, match=r"LegParams.inertia\[2, 1\] = \[\[1, 0, 0\], \[0, 1, 0\], \[0, 0, 3\]\] kg m\^2 "
                       r"\(link 1 of leg 2 of a batch of shape \(3,\)\) has principal moments \[1, 1, 3\]; "
                       "expected each to be at most the sum of the other two"):
        jaxleg.LegParams(**{**batch._asdict(), "inertia": inertia})


def test_a_batch_with_one_bad_leg_names_that_leg_and_integers_become_floats():
    batch = jaxleg.perturb(jax.random.key(0), jaxleg.LegParams.default(), 3000)
    mass = np.array(batch.mass)
    mass[1234, 1] = -2.0
    with pytest.raises(ValueError, match=r"LegParams.mass\[1234\] = \[.*, -2.0\]") as error:
        jaxleg.LegParams(**{**batch._asdict(), "mass": mass})
    assert len(str(error.value)) < 300
    with pytest.raises(ValueError, match=r"LegParams.upper_length has shape \(1,\)"):
        jaxleg.LegParams(**{**jaxleg.LegParams.default()._asdict(), "upper_length": np.array([0.4])})
    p = jaxleg.LegParams(upper_length=1, lower_length=1, mass=[3, 1], com=[[0, 0, 0], [0, 0, 0]],
                         inertia=np.stack([np.eye(3, dtype=int)] * 2))
    assert np.issubdtype(p.mass.dtype, np.floating) and np.issubdtype(p.inertia.dtype, np.floating)
    jaxleg.perturb(jax.random.key(0), p, 2, mass_spread=0.1)  # works on what came in as integers


def test_quintic_refuses_the_gimbal_lock_as_multisine_does():
    with pytest.raises(ValueError, match=r"waypoints\[1\] has q_y_hip = 1.6"):
        jaxleg.quintic([[0, 0, 0, 0], [0, 1.6, 0, 0]], [0, 1])
    with pytest.raises(ValueError, match="gimbal lock"):
        jaxleg.multisine([0, 0, 0, 0.9], np.zeros((4, 1)), np.zeros((4, 1)), 1.0, lower=(-1, -1.6, -1, 0))


class _Accepted(Exception):
    """Raised where a command would start its work: every check before it passed."""


@pytest.fixture
def dry_run(monkeypatch):
    """Stop each command where the work starts, and leave JAX's configuration alone."""
    from jaxleg import _folder, _tuning
    for command in (cli._simulate, cli._montecarlo, cli._tune):
        monkeypatch.setattr(command, "setup_jax", lambda dtype, split_cpu=False: jax)
    stop = lambda *a, **k: (_ for _ in ()).throw(_Accepted())
    monkeypatch.setattr(_folder, "exclusive", stop)  # montecarlo: after validation and the memory estimate
    monkeypatch.setattr(jaxleg.rollout, "lower", stop)  # simulate
    monkeypatch.setattr(_tuning, "tune", stop)  # tune
    monkeypatch.setattr(jaxleg.tuning, "tune", stop)


def _options(command: str) -> list[str]:
    sub = cli.parser()._subparsers._group_actions[0].choices[command]
    return [a.option_strings[-1] for a in sub._actions if a.option_strings and a.option_strings[-1] != "--help"]


VALUES = st.one_of(st.sampled_from(["0", "-1", "1e308", "1e22", "nan", "inf", "-inf", "0.015", "1.004", "abc", "",
                                    "1000000000", "3", "0.5", "on", "off", "ideal", "paper", "float32", "/proc",
                                    "2e-5", "99999999999999999999"]),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-5, 10**12).map(str))
CASES = [(command, option) for command in ("simulate", "montecarlo", "tune") for option in _options(command)]


@pytest.mark.parametrize("command, option", CASES, ids=[f"{c}{o}" for c, o in CASES])
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(value=VALUES)
def test_any_option_value_is_accepted_or_refused_in_one_line_naming_it(dry_run, tmp_path, capsys, monkeypatch,
                                                                       command, option, value):
    monkeypatch.chdir(tmp_path)  # a relative --out value is made here, not in the repository
    flags = {a.option_strings[-1]: a for a in cli.parser()._subparsers._group_actions[0].choices[command]._actions
             if a.option_strings}
    takes_value = flags[option].nargs != 0
    argv = [command, option] + ([value] if takes_value else [])
    if option != "--out":
        argv += ["--out", str(tmp_path / "out")]
    try:
        cli.main(argv)
    except _Accepted:
        return
    except SystemExit as exit_info:
        err = capsys.readouterr().err.strip()
        assert exit_info.code == 2, (argv, err)
        assert len(err.splitlines()) == 1, (argv, err)
        named = re.search(r"argument (--[\w-]+)", err)  # the option at fault (or the one it clashes with)
        assert named and named.group(1) in flags, (argv, err)
        assert "Traceback" not in err
        return
    pytest.fail(f"{argv} neither stopped at the work nor was refused")
