"""Fast start, checked in fresh processes: ``replay --version``, ``replay --help`` and
``replay estimate --help`` load none of the numerics or the viewer, and the first run after an
install (an empty numba cache) says that it compiles. Timings: bench/bench_startup.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

HEAVY = ("rerun", "scipy", "filterpy", "numba", "pyarrow", "replay.viz.scene", "mcap")

PROBE = """
import json, sys
from replay.cli import app
try:
    app({args!r}, prog_name="replay")
except SystemExit:
    pass
sys.stderr.write("MODULES " + json.dumps(sorted(sys.modules)) + "\\n")
"""


def _modules(args: list[str]) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(args=args)], capture_output=True, text=True, timeout=60
    )
    line = next(x for x in out.stderr.splitlines() if x.startswith("MODULES "))
    return set(json.loads(line.removeprefix("MODULES ")))


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if m.split(".")[0] in HEAVY or m in HEAVY)


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["estimate", "--help"]])
def test_startup_loads_no_numerics(args):
    modules = _modules(args)
    assert not _heavy(modules), _heavy(modules)
    if args == ["--version"]:
        assert "numpy" not in modules


@pytest.mark.parametrize("quiet", [False, True])
def test_estimate_loads_only_what_it_uses(tmp_path, orbital_estimate, quiet):
    """A missing input, an output that is a directory, a --start after the data: refused
    before the numerics load; an estimate loads neither typer's pydantic adapters, pyarrow
    (Parquet export) nor scipy (the UKF, scoring, the viewer), with the kernels' build not
    numba, and with -q (nothing printed) not rich."""
    _, flight, _ = orbital_estimate
    q = ["-q"] if quiet else []
    numerics = {"scipy", "numba", "filterpy", "pyarrow", "pydantic", "rerun"}
    for args in (
        ["estimate", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "a.mcap"), *q],
        ["estimate", str(flight), "-o", str(tmp_path), *q],  # a directory
        ["estimate", str(flight), "-o", str(tmp_path / "c.mcap"), "--start", "2099-01-01", *q],
    ):
        assert not {m.split(".")[0] for m in _modules(args)} & numerics, args
    out = tmp_path / "d.mcap"
    modules = _modules(["estimate", str(flight), "-o", str(out), *q])
    loaded = {m.split(".")[0] for m in modules}
    assert out.is_file() and "estimator.estimation.pipeline" in modules  # the estimate ran
    unused = {"pydantic", "pyarrow", "scipy"} | ({"rich"} if quiet else set())
    from estimator.dynamics.models import AHEAD_OF_TIME
    from estimator.estimation import kalman_kernels

    if AHEAD_OF_TIME and kalman_kernels.AHEAD_OF_TIME:  # the builds (docs/ARCHITECTURE.md)
        unused.add("numba")
    assert not loaded & unused, loaded & unused


def test_rrd_loads_neither_scipy_nor_pymsis(tmp_path, orbital_estimate):
    """``replay rrd`` without --truth: the orbit's spline is numpy's (replay.viz.spline) and no
    air density is computed, so neither scipy nor pymsis loads."""
    _, _, estimate = orbital_estimate
    out = tmp_path / "e.rrd"
    loaded = {m.split(".")[0] for m in _modules(["rrd", str(estimate), "-o", str(out), "-q"])}
    assert out.is_file() and "rerun" in loaded
    assert not loaded & {"scipy", "pymsis"}, loaded & {"scipy", "pymsis"}


# the kernels an estimate compiles (the session's estimate fills their cache); the gravity
# kernels are compiled only by orbit propagation, which an estimate from a TLE never runs
COMPILE_PROBE = """
import estimator.dynamics.models
from replay import console
console.announce_compilation()
"""
# as replay estimate asks: the entry kernels it calls (estimator.environment.gravity, loaded
# but never called by an estimate from a TLE, must not make a warm run announce)
ENTRY_PROBE = """
import estimator.environment.gravity
from estimator.dynamics import models
from replay import console
console.announce_compilation(kernels=models.ENTRY_KERNELS)
"""


# a run of the entry kernels, which fills numba's cache (compiles only where it is cold)
FILL_PROBE = """
import numpy as np
from estimator.dynamics import models
from simulator.analytic import circular_environment
env = circular_environment("2020-01-01T00:00:00", 600.0, 10.0)
model = models.MotionModel("solar", 0.16, -0.45, 0.01)
g0, w0, prm = np.eye(3), np.full(3, 1e-3), np.zeros(model.n_params)
models.flow(model, env, 0.0, 60.0, g0, w0, prm)
models.angular_acceleration(model, env, np.arange(3), g0, w0, prm)
"""


def test_compile_notice_on_an_empty_numba_cache_only(tmp_path):
    """Just in time (no ahead-of-time build, here forced by its variable): an empty
    NUMBA_CACHE_DIR (a fresh install) gives the notice; the cache the session's estimate filled,
    silence."""
    from estimator.dynamics.models import JIT_ENV

    jit = {**os.environ, JIT_ENV: "1"}
    for probe in (COMPILE_PROBE, ENTRY_PROBE):
        fresh = subprocess.run(
            [sys.executable, "-c", probe],
            capture_output=True,
            text=True,
            env={**jit, "NUMBA_CACHE_DIR": str(tmp_path)},
            timeout=60,
        )
        assert "compiling numerical kernels (first run only)" in fresh.stderr
        subprocess.run([sys.executable, "-c", FILL_PROBE], env=jit, timeout=600, check=True)
        cached = subprocess.run(
            [sys.executable, "-c", probe], capture_output=True, text=True, env=jit, timeout=60
        )
        assert cached.stderr == ""


AOT_PROBE = """
import sys
from estimator.dynamics import models
from replay import console
console.announce_compilation(kernels=models.ENTRY_KERNELS)
print(models.AHEAD_OF_TIME, "numba" in sys.modules)
"""


def test_ahead_of_time_kernels_load_without_numba(tmp_path):
    """With the ahead-of-time build (``make``; ``python -m replay.aot``) a run on an empty numba
    cache neither imports numba nor announces a compilation; with the variable set it is not
    used."""
    from estimator.dynamics.models import AHEAD_OF_TIME, JIT_ENV

    if not AHEAD_OF_TIME and JIT_ENV not in os.environ:
        pytest.skip("no ahead-of-time build of the kernels here (python -m replay.aot)")
    env = {k: v for k, v in os.environ.items() if k != JIT_ENV}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    run = subprocess.run(
        [sys.executable, "-c", AOT_PROBE], capture_output=True, text=True, env=env, timeout=60
    )
    if run.stdout.split() != ["True", "False"]:
        pytest.skip("no ahead-of-time build of the kernels here (python -m replay.aot)")
    assert run.stderr == ""
    forced = subprocess.run(
        [sys.executable, "-c", AOT_PROBE],
        capture_output=True,
        text=True,
        env={**env, JIT_ENV: "1"},
        timeout=60,
    )
    assert forced.stdout.split() == ["False", "True"]


def test_every_numba_kernel_is_cached_on_disk():
    """Every ``@njit``/``@numba.njit``/``@jit`` in estimator/ and simulator/ has ``cache=True``
    (else each process compiles it again)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    found = 0
    numba_names = ("njit", "jit", "vectorize", "guvectorize")

    def callee(node: ast.expr) -> str:
        return node.attr if isinstance(node, ast.Attribute) else getattr(node, "id", "")

    for path in [*root.glob("estimator/**/*.py"), *root.glob("simulator/**/*.py")]:
        tree = ast.parse(path.read_text())
        # decorators made by a numba call: ``_helper = njit(cache=True, ...)`` (also annotated,
        # or under the module's ``if`` between the ahead-of-time build and numba)
        made = {
            t.id: node.value
            for node in ast.walk(tree)
            if isinstance(node, ast.Assign | ast.AnnAssign)
            and isinstance(node.value, ast.Call)
            and callee(node.value.func) in numba_names
            for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
            if isinstance(t, ast.Name)
        }
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef):
                continue
            for dec in node.decorator_list:
                call = dec if isinstance(dec, ast.Call) else None
                target = call.func if call else dec
                name = callee(target)
                if call is None and name in made:
                    call, name = made[name], callee(made[name].func)
                if name in numba_names:
                    found += 1
                    cache = [k for k in (call.keywords if call else []) if k.arg == "cache"]
                    assert cache and getattr(cache[0].value, "value", None) is True, (
                        f"{path.relative_to(root)}: {node.name} is compiled without cache=True"
                    )
    assert found > 10  # the kernels of models, gravity and the simulator were seen


QUICK_EXIT_PROBE = """
import atexit, sys
class Teardown:  # collected only by the interpreter's teardown
    def __del__(self):
        sys.stderr.write("teardown ran\\n")
keep = Teardown()
atexit.register(lambda: sys.stderr.write("atexit ran\\n"))
sys.argv = ["replay", *{args!r}]
from replay.cli import app
app(prog_name="replay")
"""


@pytest.mark.parametrize("command", ["estimate", "export"])
def test_an_estimate_ends_without_the_teardown(tmp_path, orbital_estimate, command):
    """``replay estimate`` (its own command line) ends by ``os._exit`` once done: the atexit
    functions run, stdout holds the whole ``--json`` object, the output reads back, the exit
    code is the command's; the interpreter's teardown (an object's ``__del__``) does not run.
    Other commands (``export``) end normally."""
    from replay.mcapfile.reader import read_flight

    _, flight, _ = orbital_estimate
    out = tmp_path / ("estimate.mcap" if command == "estimate" else "export")
    args = [command, str(flight), "-o", str(out)] + (["--json"] if command == "estimate" else [])
    run = subprocess.run(
        [sys.executable, "-c", QUICK_EXIT_PROBE.format(args=args)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    if command == "estimate":
        assert run.stderr.endswith("atexit ran\n"), run.stderr  # and no teardown after it
        assert json.loads(run.stdout)["output"] == str(out)
        assert len(read_flight(out).tables["/estimate/smoothed"].t) > 0
    else:
        assert run.stderr.endswith("atexit ran\nteardown ran\n"), run.stderr
        assert (out / "README.txt").exists()
