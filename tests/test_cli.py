"""The `jaxroll` command: argument parsing and every error path in-process (fast),
the computations against the library, and two real subprocesses (the installed
entry point and `jaxroll demo` writing its picture)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr
from jaxroll import _cli

FLOAT64 = jax.config.jax_enable_x64
ROOT = Path(__file__).resolve().parent.parent
PF = "0.5,1,2,-1,0.3"


@pytest.fixture(autouse=True)
def _keep_jax_config(monkeypatch):
    # In-process runs must not change the test session's JAX configuration (x64,
    # persistent cache, equinox error mode): conftest owns it.
    monkeypatch.setattr(_cli, "configure_jax", lambda use_cache=True: None)


def run(capsys, *argv):
    code = _cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def error_line(err: str) -> str:
    """The error of a run: exactly one line starting with 'jaxroll: error:'."""
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("jaxroll: error:")]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------- parsing


def test_help_everywhere(capsys):
    for argv in ([], ["demo"], ["plan"], ["rank"], ["holonomy"], ["bench"]):
        code, out, err = run(capsys, *argv, "--help")
        assert code == 0 and "usage: jaxroll" in out and not err
    code, out, _ = run(capsys)
    assert code == 2 and "demo" in out and "holonomy" in out
    code, out, _ = run(capsys, "--version")
    assert code == 0 and jr.__version__ in out


@pytest.mark.parametrize(
    "text, value",
    [
        ("0.5", 0.5),
        ("-1e-3", -1e-3),
        ("pi/2", np.pi / 2),
        ("-2*pi/3", -2 * np.pi / 3),
        ("2**-1", 0.5),
        (3, 3.0),
    ],
)
def test_numbers(text, value):
    assert _cli.number(text, "x") == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text", ["abc", "1/0", "__import__('os')", "inf", "1,2", ""])
def test_bad_numbers(text):
    with pytest.raises(_cli.CLIError, match="expected"):
        _cli.number(text, "x")


def test_negative_values_are_not_options():
    argv = _cli._merge_negative_values(
        ["plan", "--p0", "-1,0,0,0,0", "--pf", "-pi/2,0"]
    )
    assert argv == ["plan", "--p0=-1,0,0,0,0", "--pf=-pi/2,0"]
    assert _cli._merge_negative_values(["rank", "--json"]) == ["rank", "--json"]


def test_surface_specs():
    s = _cli.make_surface("ellipsoid:a=1,b=0.8,c=1.3")
    assert isinstance(s, jr.Ellipsoid)
    # the axes in the default dtype (float32: 0.8 is 0.800000011920929)
    assert [float(s.a), float(s.b), float(s.c)] == pytest.approx(
        [1.0, 0.8, 1.3], rel=1e-15 if FLOAT64 else 1e-7
    )
    assert float(_cli.make_surface("sphere:radius=pi").radius) == pytest.approx(np.pi)
    assert float(_cli.make_surface(" Sphere ").radius) == 1.0
    t = _cli.make_surface({"type": "torus", "R": 3, "r": 0.5})
    assert (float(t.R), float(t.r)) == (3.0, 0.5)
    f = _cli.make_surface("football:c=2")
    assert (float(f.a), float(f.c)) == (1.0, 2.0)
    assert isinstance(_cli.make_surface("plane"), jr.Plane)
    assert isinstance(_cli.make_surface("cylinder:radius=2"), jr.Cylinder)
    assert isinstance(_cli.make_surface("disk"), jr.Disk)


def test_surface_from_user_file(tmp_path):
    f = tmp_path / "mysurf.py"
    f.write_text(
        "import jax.numpy as jnp\nimport jaxroll as jr\n"
        "CAP = jr.ParametricSurface(lambda q: jnp.stack([q[0], q[1], "
        "1 - q[0]**2 - q[1]**2]), (-0.5, -0.5), (0.5, 0.5), flip_normal=False)\n"
        "def make():\n    return jr.Sphere(2.0)\n"
        "NOT_A_SURFACE = 3\n"
    )
    cap = _cli.make_surface(f"{f}:CAP")
    assert isinstance(cap, jr.ParametricSurface)
    assert np.allclose(np.asarray(cap.embed(jnp.array([0.1, 0.2]))), [0.1, 0.2, 0.95])
    assert float(_cli.make_surface(f"{f}:make").radius) == 2.0
    assert isinstance(_cli.make_surface(str(f)), jr.ParametricSurface)  # the only one
    with pytest.raises(_cli.CLIError, match="has no name 'NOPE'.*CAP"):
        _cli.make_surface(f"{f}:NOPE")
    with pytest.raises(_cli.CLIError, match="is a int, not a jaxroll surface"):
        _cli.make_surface(f"{f}:NOT_A_SURFACE")
    bad = tmp_path / "broken.py"
    bad.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(_cli.CLIError, match="error while running .*RuntimeError: boom"):
        _cli.make_surface(f"{bad}:X")


# ---------------------------------------------------- every error path


@pytest.mark.parametrize(
    "argv, message",
    [
        # unknown surface
        (["plan", "--obj1", "spere", "--pf", PF], "unknown surface 'spere'"),
        (["rank", "--obj2", "cube"], "--obj2: unknown surface 'cube'"),
        # bad parameters
        (
            ["plan", "--obj1", "sphere:radius=abc", "--pf", PF],
            "parameter radius of sphere: expected a number",
        ),
        (
            ["plan", "--obj1", "sphere:radius=-1", "--pf", PF],
            "--obj1: Sphere: `radius` must be positive",
        ),
        (
            ["plan", "--obj1", "sphere:rad=1", "--pf", PF],
            "unknown parameter 'rad' for sphere (expected: radius)",
        ),
        (
            ["plan", "--obj1", "sphere:radius", "--pf", PF],
            "malformed parameter 'radius'",
        ),
        (["rank", "--obj1", "torus:R=1,r=2"], "need R > r"),
        (
            ["plan", "--obj1", "plane:radius=1", "--pf", PF],
            "unknown parameter 'radius' for plane (expected: no parameters)",
        ),
        (["plan", "--obj1", "sphere", "--obj2", "disk", "--pf", PF], "only be obj1"),
        (
            ["plan", "--obj1", "missing.py:S", "--pf", PF],
            "surface file 'missing.py' not found",
        ),
        # bad configurations
        (
            ["plan", "--obj1", "sphere", "--pf", "1,2,3"],
            "--pf: expected 5 numbers, got 3",
        ),
        (
            ["plan", "--obj1", "sphere", "--pf", PF, "--charts0", "0,5"],
            "chart 5 of obj2 does not exist",
        ),
        (
            ["plan", "--obj1", "sphere", "--pf", "2,0,0,0,0"],
            "contact point on obj1 is outside its chart 0",
        ),
        (["plan", "--obj1", "sphere"], "give the target --pf"),
        (["plan", "--pf", PF], "give --obj1"),
        (["rank", "--depth", "9"], "--depth must be between 1 and 6"),
        (["rank", "--sweep", "obj2.radius"], "expected objN.param=start:stop:count"),
        (
            ["rank", "--sweep", "obj2.height=0:1:5", "--obj2", "sphere"],
            "sphere has no parameter 'height'",
        ),
        (["holonomy", "--radius", "-1"], "--radius must be positive"),
        (["holonomy", "--at", "3,0"], "outside chart 0 of obj1"),
        # usage
        (["frob"], "invalid choice: 'frob'"),
        (["plan", "--seed", "x"], "plan: argument --seed: invalid int value"),
        (["bench", "--dir", "/nonexistent/bench"], "is not a folder"),
    ],
)
def test_error_paths(capsys, argv, message):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert message in error_line(err)


def test_malformed_files(capsys, tmp_path):
    cases = {
        "bad.toml": ('obj1 = "sphere"\nobj2 = plane\n', "bad.toml: not valid TOML"),
        "bad.json": ('{"obj1": "sphere", "pf": [1, 2', "bad.json: not valid JSON"),
        "key.json": (
            '{"obj1": "sphere", "pf": [0,0,0,0,0], "speed": 1}',
            "unknown key 'speed'",
        ),
        "list.json": ("[1, 2, 3]", "expected a table of keys"),
        "p0.toml": (
            'obj1 = "sphere"\npf = [0,0,0,0,0]\np0 = 3\n',
            "p0 must be a list of numbers",
        ),
        "opt.toml": (
            'obj1 = "sphere"\npf = [0,0,0,0,0]\n[options]\nseed = "a"\n',
            "option seed must be an integer",
        ),
        "optkey.toml": (
            'obj1 = "sphere"\npf = [0,0,0,0,0]\n[options]\nfoo = 1\n',
            "unknown option 'foo'",
        ),
        "short.toml": (
            'obj1 = "sphere"\npf = [0, 0, 0]\n',
            "expected 5 numbers, got 3",
        ),
        "surf.toml": ("obj1 = 5\npf = [0,0,0,0,0]\n", "obj1 must be a surface"),
        "table.toml": ("pf = [0,0,0,0,0]\n[obj1]\nradius = 1\n", "needs a 'type'"),
        "conf.yaml": ("obj1: sphere\n", "expected a .json or .toml file"),
    }
    for name, (text, message) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        code, _, err = run(capsys, "plan", "--file", path)
        assert code == 2, name
        assert message in error_line(err), name
    code, _, err = run(capsys, "plan", "--file", tmp_path / "none.toml")
    assert code == 2 and "not found" in error_line(err)


def test_config_file_is_read(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        'obj1 = "ellipsoid:a=1,b=0.8,c=1.3"\nname = "e"\n'
        "p0 = { coords = [0, 0, 0, 0, 0], charts = [1, 0] }\n"
        'pf = [0.3, "pi/4", 1, -0.5, 0.2]\n[options]\nseed = 3\nrestarts = 2\n'
    )
    data = _cli.read_config_file(str(path))
    assert data["charts0"] == [1, 0] and data["options"] == {"seed": 3, "restarts": 2}
    pair = _cli.make_pair(data["obj1"], "plane")
    pf = _cli.make_config(pair, data["pf"], None, "pf")
    assert np.allclose(np.asarray(pf.coords), [0.3, np.pi / 4, 1, -0.5, 0.2])


def test_unreachable_message(capsys, monkeypatch, tmp_path):
    # The CLI's handling of an unreachable target (the real computation is the slow
    # test below): one line, exit code 1, no plan file written.
    p0, pf = jr.Config(jnp.zeros(5)), jr.Config(jnp.array([0.2, 0.1, 0.3, -0.2, 0.5]))
    traj = jr.Trajectory(
        ts=jnp.zeros(1),
        states=jnp.zeros((1, 5)),
        charts=jnp.zeros((1, 2), jnp.int32),
        poses=jnp.eye(4)[None],
        omega=jnp.zeros((1, 2)),
        length=jnp.zeros(1),
        final_state=jnp.zeros(5),
        final_charts=jnp.zeros(2, jnp.int32),
        final_length=jnp.zeros(()),
        result=jr.RESULTS.unreachable,
        num_steps=jnp.asarray(0),
    )
    fake = jr.Plan(
        result=jr.RESULTS.unreachable,
        error=jnp.asarray(0.75),
        trajectory=traj,
        segments=(),
        length=jnp.asarray(0.0),
        p0=p0,
        pf=pf,
        detail="(the target is not on the 2-dimensional leaf)",
    )
    monkeypatch.setattr(jr, "plan", lambda *a, **k: fake)
    code, out, err = run(
        capsys,
        "plan",
        "--obj1",
        "sphere:radius=1",
        "--obj2",
        "sphere:radius=1",
        "--pf",
        "0.2,0.1,0.3,-0.2,0.5",
        "--out",
        tmp_path,
    )
    assert code == 1
    line = error_line(err)
    assert "the target is not reachable from the start" in line
    assert "2-dimensional leaf" in line
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.skipif(not FLOAT64, reason="float64 planning")
def test_unreachable_target_real(capsys, tmp_path):
    code, out, err = run(
        capsys,
        "plan",
        "--obj1",
        "sphere:radius=1",
        "--obj2",
        "sphere:radius=1",
        "--pf",
        "0.2,0.1,0.3,-0.2,0.5",
        "--out",
        tmp_path,
        "--json",
    )
    assert code == 1
    assert "the target is not reachable from the start" in error_line(err)
    assert json.loads(out)["status"] == "unreachable"


# ------------------------------------------------------ computations


@pytest.mark.skipif(not FLOAT64, reason="float64 planning")
def test_plan_json_matches_python_plan(capsys, tmp_path):
    code, out, err = run(
        capsys,
        "plan",
        "--obj1",
        "sphere:radius=1",
        "--obj2",
        "plane",
        "--p0",
        "0,0,0,0,0",
        "--pf",
        PF,
        "--json",
        "--no-picture",
        "--out",
        tmp_path,
    )
    assert code == 0, err
    rec = json.loads(out)  # stdout is exactly one JSON object
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    ref = jr.plan(pair, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
    want = ref.summary()
    assert rec["status"] == want["status"] == "converged"
    assert rec["segments"] == want["segments"]
    assert rec["num_samples"] == want["num_samples"]
    assert rec["length"] == pytest.approx(want["length"], rel=1e-12)
    assert rec["error"] == pytest.approx(want["error"], abs=1e-12)
    assert rec["error"] < 1e-9
    assert np.allclose(
        rec["final"]["coords"], np.asarray(ref.trajectory.final.coords), atol=1e-9
    )
    assert rec["pf"]["coords"] == [0.5, 1.0, 2.0, -1.0, 0.3]
    saved = jr.load_plan(rec["files"]["plan"])
    assert np.allclose(
        np.asarray(saved.trajectory.states),
        np.asarray(ref.trajectory.states),
        atol=1e-9,
    )
    assert "status    converged" in err  # the human summary went to stderr


@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_rank_equal_balls_not_controllable(capsys):
    code, out, err = run(
        capsys, "rank", "--obj1", "sphere:radius=1", "--obj2", "sphere:radius=1"
    )
    assert code == 0, err
    assert "not controllable" in out and "rank 2 < dim P = 5" in out
    code, out, _ = run(
        capsys,
        "rank",
        "--obj1",
        "sphere:radius=1",
        "--obj2",
        "sphere:radius=1",
        "--json",
    )
    rec = json.loads(out)
    assert rec["rank"] == 2 and rec["controllable"] is False
    assert rec["growth_vectors"] == [[2, 2, 2]]


@pytest.mark.slow
def test_rank_controllable_pairs(capsys):
    for obj1, obj2, rank in (("sphere", "plane", 5), ("disk", "plane", 4)):
        code, out, _ = run(capsys, "rank", "--obj1", obj1, "--obj2", obj2, "--json")
        rec = json.loads(out)
        assert code == 0 and rec["rank"] == rank and rec["controllable"] is True


@pytest.mark.slow
def test_rank_sweep_finds_rho_one(capsys, tmp_path):
    code, out, err = run(
        capsys,
        "rank",
        "--sweep",
        "obj2.radius=0.5:2:7",
        "--obj2",
        "sphere",
        "--samples",
        "4",
        "--json",
        "--out",
        tmp_path,
    )
    assert code == 0, err
    rec = json.loads(out)
    assert rec["rank"] == 5
    assert any(abs(d["value"] - 1.0) < 1e-6 and d["rank"] == 2 for d in rec["drops"])
    assert (tmp_path / "rank-map.png").stat().st_size > 0
    assert "sweep obj2.radius" in err  # human-readable notes go to stderr


@pytest.mark.slow
@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_holonomy_matches_gauss_bonnet(capsys):
    code, out, _ = run(capsys, "holonomy", "--radius", "0.5", "--json")
    rec = json.loads(out)
    assert code == 0
    assert rec["delta_psi"] == pytest.approx(-0.769171448, abs=1e-8)
    assert rec["closed_form"] == pytest.approx(-0.769171448, abs=1e-9)
    assert abs(rec["difference"]) < 1e-8 and rec["trace_gap"] > 0.1


# ---------------------------------------------------------------- bench


def test_bench_table_only(capsys, tmp_path):
    bench = tmp_path / "bench"
    (bench / "results").mkdir(parents=True)
    (bench / "make_table.py").write_text((ROOT / "bench" / "make_table.py").read_text())
    (bench / "results" / "a.json").write_text(
        json.dumps(
            {
                "title": "A",
                "results": [
                    {"pair": "ball", "plans_per_s": 123.456, "success_rate": 1.0}
                ],
            }
        )
    )
    (bench / "results" / "broken.json").write_text("{")
    code, out, err = run(capsys, "bench", "--dir", bench, "--table-only")
    assert code == 0, err
    assert "| pair | plans_per_s | success_rate |" in out
    assert "| ball | 123 | 100.0% |" in out
    assert "broken.json: unreadable" in out


def test_readme_startup_block_is_the_latency_table(tmp_path):
    # `make_table --readme` rewrites the README's startup block from startup.json:
    # the whole latency table that bench/startup.py wrote, and where it was measured.
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        import make_table
    finally:
        sys.path.pop(0)
    results = tmp_path / "results"
    results.mkdir()
    table = "| call | tree | empty cache: first |\n|---|---|---|\n| `jr.plan` | after | 2 s |"
    (results / "startup.json").write_text(
        json.dumps(
            {
                "markdown": table,
                "trees": {
                    "before": {"commit": "abc1234"},
                    "after": {"commit": "def5678"},
                },
                "rounds": 1,
                "machine": {"cpu": "Some CPU", "nproc": 2, "jax": "0.10.2"},
                "date": "2026-12-22 00:49 UTC",
            }
        )
    )
    readme = tmp_path / "README.md"
    readme.write_text(
        "x\n<!-- bench-table:start -->\n<!-- bench-table:end -->\n"
        "<!-- startup:start -->\nold\n<!-- startup:end -->\n"
    )
    assert make_table.update_readme(readme, "| t |", results)
    text = readme.read_text()
    assert table in text and "old" not in text
    assert "`before` = abc1234, `after` = def5678" in text
    assert "Some CPU" in text and "2026-12-22 00:49 UTC" in text
    (results / "startup.json").write_text("{")
    assert "Not measured yet" in make_table.startup_table(results)


# ---------------------------------------------------- real processes


def _env(cache):
    env = dict(os.environ, JAXROLL_CACHE_DIR=str(cache))
    env.pop("EQX_ON_ERROR", None)
    return env


def test_entry_point_error_is_one_line(tmp_path):
    exe = Path(sys.executable).parent / "jaxroll"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "jaxroll"]
    proc = subprocess.run(
        cmd + ["plan", "--obj1", "sphere:radius=oops", "--pf", PF],
        capture_output=True,
        text=True,
        env=_env(tmp_path / "cache"),
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "jaxroll: error: --obj1: parameter radius of sphere: expected a number "
        "(e.g. 0.5, -1e-3, pi/2), got 'oops'."
    ]
    assert proc.stdout == ""


def test_console_command_freezes_its_imports_and_exits_with_the_code(monkeypatch):
    # `run` (the console script, `python -m jaxroll`) is `main` in its own process:
    # it exits with main's code and moves the objects of its imports, and what is
    # left at exit, out of the garbage collector's reach; `main` alone never does.
    import gc

    freezes = []
    monkeypatch.setattr(gc, "freeze", lambda: freezes.append(len(sys.modules)))
    monkeypatch.setattr(_cli, "_OWN_PROCESS", False)
    assert _cli.main(["holonomy", "--radius", "0.3"]) == 0
    assert freezes == []
    for argv, code, n in (
        (["holonomy", "--radius", "0.3"], 0, 2),
        (["holonomy", "--bogus"], 2, 1),
    ):
        freezes.clear()
        monkeypatch.setattr(sys, "argv", ["jaxroll", *argv])
        with pytest.raises(SystemExit) as e:
            _cli.run()
        assert e.value.code == code
        # after the imports (jax configured) and at exit; an argument error comes first
        assert len(freezes) == n and "jaxroll" in sys.modules


def test_demo_writes_png_and_plan(tmp_path):
    # The command's own compilation cache (as `jaxroll demo` uses it), so later runs
    # of the suite start warm without pytest's cache plugin.
    cache = _cli.cache_dir() or tmp_path / "cache"
    proc = subprocess.run(
        [sys.executable, "-m", "jaxroll", "demo"],
        capture_output=True,
        text=True,
        env=_env(cache),
        cwd=tmp_path,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    png, plan_file = tmp_path / "jaxroll-demo.png", tmp_path / "jaxroll-demo.json"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote jaxroll-demo.png" in proc.stdout
    assert "wrote jaxroll-demo.json" in proc.stdout
    assert "status    converged" in proc.stdout
    plan = jr.load_plan(plan_file)
    assert plan.status == "converged" and float(plan.error) < 1e-9
    assert [s.role for s in plan.segments][0] == "step 1"
    assert np.allclose(np.asarray(plan.pf.coords), _cli.DEMO_PF)


# ------------------------------------------------------------- progress


def test_progress_silent_by_default(capsys):
    # No meter (or diffrax's NoProgressMeter) prints nothing and adds nothing.
    with jr.Progress(None, total=10) as bar:
        bar.update(10)
    with jr.Progress(diffrax.NoProgressMeter(), total=3) as bar:
        bar.update(3)
    assert capsys.readouterr() == ("", "")
    with pytest.raises(TypeError, match="diffrax progress meter"):
        jr.Progress("bar", total=3)


def test_progress_drives_a_diffrax_meter(capsys):
    # One implementation: jr.Progress steps a diffrax meter; the fractions printed
    # are the counts done over the total, ending at 100% exactly once.
    with jr.Progress(diffrax.TextProgressMeter(minimum_increase=0.0), total=4) as bar:
        for _ in range(4):
            bar.update(1)
    lines = capsys.readouterr().out.split()
    assert lines == ["0.00%", "25.00%", "50.00%", "75.00%", "100.00%"]


def test_long_calls_take_a_progress_meter(capsys):
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    report = jr.controllability(
        pair,
        num_samples=4,
        progress_meter=diffrax.TextProgressMeter(minimum_increase=0.0),
    )
    assert report.verdict == "controllable"
    out = capsys.readouterr().out.split()
    assert out[0] == "0.00%" and out[-1] == "100.00%"
    with pytest.raises(TypeError, match="progress_meter"):
        jr.controllability(pair, num_samples=4, progress_meter=True)
    # A lift hands the meter to diffrax (its own meter inside the program). A
    # ball-plane plan takes the meter too; its polygons are lifted in closed form
    # (the rotation route: no solver steps), so its meter has nothing to show.
    square = jr.curves.Polyline(jnp.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5]]))
    jr.lift(
        pair,
        jnp.zeros(5),
        square,
        route="chart",
        progress_meter=diffrax.TextProgressMeter(minimum_increase=0.0),
    )
    out = capsys.readouterr().out.split()
    assert out[0] == "0.00%" and out[-1] == "100.00%"
    pf = jnp.array([0.5, 1.0, 2.0, -1.0, 0.3])
    res = jr.plan(
        pair, jnp.zeros(5), pf, n_save=5, progress_meter=diffrax.TextProgressMeter()
    )
    assert res.status == "converged"
    assert float(res.error) < (1e-9 if FLOAT64 else 1e-3)  # the default tol
