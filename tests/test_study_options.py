"""benchmarks/sensitivity.py's options: every bad one refused in one line, status 2, before any work."""

import importlib.util
import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("sensitivity", ROOT / "benchmarks" / "sensitivity.py")
sensitivity = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sensitivity)


def _refused(argv, capsys) -> str:
    with pytest.raises(SystemExit) as stop:
        sensitivity.options(argv)
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("sensitivity.py: error: argument "), lines
    return lines[-1]


@pytest.mark.parametrize("option, value", [
    ("--duration", "0"), ("--duration", "-1"), ("--duration", "nan"), ("--duration", "0.5"), ("--duration", "1.004"),
    ("--duration", "inf"), ("--chunk", "-1"), ("--tune-iters", "-1"), ("--legs", "0"), ("--seed", "-1"),
    ("--seed", "1.5")])
def test_a_bad_number_is_refused_naming_the_option(option, value, tmp_path, capsys):
    assert f"argument {option}" in _refused([option, value, "--out", str(tmp_path)], capsys)


def test_bad_files_are_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    assert "--tuned: " in _refused(["--tuned", str(tmp_path / "missing.json"), "--out", str(out)], capsys)
    malformed = tmp_path / "summary.json"
    malformed.write_text('{"tuned": {"sin_coef": [[1, 2]], "cos_coef": [[1, 2]]}}')
    assert "expected two equal (4, H)" in _refused(["--tuned", str(malformed), "--out", str(out)], capsys)
    malformed.write_text("{not json")
    assert "is not a tune summary.json" in _refused(["--tuned", str(malformed), "--out", str(out)], capsys)
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert "is a file; expected a folder" in _refused(["--out", str(a_file)], capsys)
    out.mkdir()
    (out / "sensitivity.json").write_text('{"settings": {}, "rows"')
    assert "is damaged" in _refused(["--out", str(out)], capsys)
    assert not any(p.name.startswith("cell_") for p in out.iterdir())


def test_leftover_cells_of_other_options_are_refused_in_one_line(tmp_path, capsys):
    """A cell's Monte Carlo folder of another --legs, its sensitivity.json gone: refused before that cell computes."""
    cell = tmp_path / "cell_00"
    cell.mkdir()
    (cell / "config.json").write_text(json.dumps({"population": {"legs": 5}}))
    status = sensitivity.main(["--legs", "2", "--duration", "1", "--tune-iters", "0", "--out", str(tmp_path)])
    assert status == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("sensitivity.py: error: argument --out: ") and "another configuration" in line, line
    assert sorted(p.name for p in cell.iterdir()) == [".lock", "config.json"]  # nothing computed there


@settings(max_examples=60, deadline=None)
@given(duration=st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1.0, 1.01, 5.0, 0.99, 2.005]),
       legs=st.integers(-3, 10**4), seed=st.integers(-3, 10), chunk=st.integers(-3, 100))
def test_any_options_are_taken_as_valid_or_refused_in_one_line(duration, legs, seed, chunk):
    argv = ["--duration", repr(duration), "--legs", str(legs), "--seed", str(seed), "--chunk", str(chunk),
            "--out", "/nonexistent/jaxleg-study"]
    valid = (math.isfinite(duration) and 1.0 <= duration <= 3600 and abs(duration / 0.01 - round(duration / 0.01))
             <= 1e-9 * duration / 0.01 and legs >= 1 and seed >= 0 and chunk >= 0)
    try:
        args = sensitivity.options(argv)
    except SystemExit as stop:
        assert stop.code == 2 and not valid, argv
    else:
        assert valid, argv
        assert (args.duration, args.legs, args.seed, args.chunk) == (duration, legs, seed, chunk)
