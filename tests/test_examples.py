"""Smoke runs of `examples/*.py` at their `--small` size, checking the numbers they
compare with the paper. Run in-process (each example's `main` returns its results),
so JAX is imported once; the heavy ones are marked slow. `examples/tour.py` is the
README's tour, verbatim: checked against the README here and run as it stands."""

import ast
import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from scipy.integrate import quad

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
README = EXAMPLES.parent / "README.md"
FLOAT64 = jax.config.jax_enable_x64
pytestmark = pytest.mark.skipif(not FLOAT64, reason="the examples run in float64")


def run_example(name, *argv):
    spec = importlib.util.spec_from_file_location(
        f"example_{name}", EXAMPLES / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(["--small", *argv])


def test_every_example_is_tested():
    tested = {
        "forms",
        "ranks",
        "holonomy",
        "lemma41_step2b",
        "algorithm41",
        "holonomy_search",
        "design_loop",
        "tour",
        "superquadric",  # smoke-run in tests/test_implicit.py
        "fingertip",  # smoke-run in tests/test_region.py
        "roll_commanded",  # smoke-run in tests/test_roll.py
        "disk_plan",  # smoke-run in tests/test_disk.py
        "fingertip_superquadric",  # run in tests/test_showcase.py (slow)
    }
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_forms(capsys):
    out = run_example("forms")
    assert out["sphere"] < 1e-12 and out["plane"] == 0.0
    assert out["football"] < 1e-12
    assert "Example 2.2" in capsys.readouterr().out


def test_forms_runs_as_a_script():
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "forms.py"), "--help"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0 and "--small" in proc.stdout


@pytest.mark.slow
def test_holonomy():
    out = run_example("holonomy")
    for r in (0.2, 0.5, 1.0):
        dpsi, closed, gap = out[r]
        assert dpsi == pytest.approx(-2 * math.pi * (1 - math.cos(r)), abs=1e-8)
        assert gap > 1e-3  # the plane trace does not close
    assert out[0.5][0] == pytest.approx(-0.769171448, abs=1e-8)


@pytest.mark.slow
def test_lemma41_step2b():
    out = run_example("lemma41_step2b")
    moved, dpsi = out["lemma"]
    assert moved == pytest.approx(math.pi / 2, abs=1e-8)
    assert abs(dpsi) == pytest.approx(math.pi / 2, abs=1e-8)
    x, dist, gap = out[0.7]
    assert x == pytest.approx(0.842114, abs=1e-6)
    assert dist == pytest.approx(0.7, abs=1e-8) and gap < 1e-12


@pytest.mark.slow
def test_ranks():
    out = run_example("ranks")
    assert out["unit ball on the plane"]["rank"] == 5
    assert out["unit ball on the plane"]["growth"] == (2, 3, 5)
    assert out["unit ball on a ball, rho = 1"]["rank"] == 2
    assert out["unit disk on the plane"]["rank"] == 4
    assert any(abs(d - 1.0) < 1e-6 for d in out["sweep_drops"])


@pytest.mark.slow
def test_algorithm41():
    out = run_example("algorithm41")
    assert out["status"] == "converged" and out["error"] < 1e-9
    assert out["slip"] < 1e-2 and out["spin"] < 1e-6


@pytest.mark.slow
def test_holonomy_search():
    out = run_example("holonomy_search")
    assert out["n"] == 256 and out["success_rate"] == 1.0
    assert np.isfinite(out["score"]) and out["score"] < 1.0


@pytest.mark.slow
def test_design_loop():
    out = run_example("design_loop")
    assert out["converged"]
    assert out["holonomy"] == pytest.approx(0.3, abs=1e-6)
    assert out["check"] == pytest.approx(0.3, abs=1e-6) and out["closure"] < 1e-6


# ------------------------------------------------------------------ the tour


def readme_tour() -> str:
    """The code blocks of the README's "A tour of the API", in order."""
    text = README.read_text()
    start = text.index("## A tour of the API")
    end = text.index("\n## ", start)
    blocks = re.findall(r"```python\n(.*?)```", text[start:end], re.S)
    return "\n\n".join(block.strip() + "\n" for block in blocks)


def tour_statements():
    """`examples/tour.py` after its docstring: (statement, its source) in order."""
    src = (EXAMPLES / "tour.py").read_text()
    return [
        (node, ast.get_source_segment(src, node)) for node in ast.parse(src).body[1:]
    ]


def test_tour_is_the_readme_tour():
    src = (EXAMPLES / "tour.py").read_text()
    first = ast.parse(src).body[1].lineno
    assert "\n".join(src.splitlines()[first - 1 :]) + "\n" == readme_tour()


@pytest.mark.slow
def test_tour(tmp_path, monkeypatch, capsys):
    """The tour as it stands, one statement at a time in one namespace (as `python
    examples/tour.py` runs it), keeping the value of each bare expression to check."""
    monkeypatch.chdir(tmp_path)
    ns, shown = {"__name__": "__main__"}, {}
    for node, source in tour_statements():
        if isinstance(node, ast.Expr):
            code = compile(ast.Expression(node.value), "tour", "eval")
            shown[source] = eval(code, ns)
        else:
            exec(compile(ast.Module([node], []), "tour", "exec"), ns)
    value = lambda key: next(v for s, v in shown.items() if key in s)
    out = capsys.readouterr().out
    assert "growth vector (2, 3, 5)" in out and "Constant rank 2" in out
    assert float(value(".max_slip")) < 1e-6
    sweep = value("jr.rank_sweep(")
    assert sweep.rank == 5
    assert np.any(np.abs(np.asarray(sweep.drop_params) - 1.0) < 1e-6)
    holonomy, minus_curvature = value("jr.holonomy(")
    assert float(holonomy) == pytest.approx(float(minus_curvature), abs=1e-9)
    # the unit ball's area inside the chart circle u^2 + v^2 < 0.3^2 (dA = cos u du dv)
    band = lambda u: 2 * math.cos(u) * math.sqrt(0.09 - u * u)
    area = quad(band, -0.3, 0.3, epsabs=1e-13)[0]
    assert float(holonomy) == pytest.approx(-area, abs=1e-9)
    assert ns["plan"].status == "converged" and float(ns["plan"].error) < 1e-9
    assert np.all(np.asarray(ns["plans"].error) < 1e-9)
    assert float(ns["design"].holonomy) == pytest.approx(0.3, abs=1e-6)
    for name in ("plan.json", "plan.png", "roll.gif"):
        assert (tmp_path / name).stat().st_size > 0
