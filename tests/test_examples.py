"""Smoke runs of `examples/*.py` at their `--small` size, checking the numbers they
compare with the paper. Run in-process (each example's `main` returns its results),
so JAX is imported once; the heavy ones are marked slow."""

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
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
