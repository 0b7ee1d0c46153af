"""Ahead-of-time build of the estimator's compiled kernels (``python -m replay.aot``).

numba's ``pycc`` compiles the entry points of :mod:`estimator.dynamics.models` (and the helpers
they call) into a CPython extension named after
:func:`~estimator.dynamics.kernel_build.source_digest`, which the models module then imports
instead of numba, and those of :mod:`estimator.estimation.kalman_kernels` (the filter's and the
smoother's steps, the models' step compiled into them) into a second one named after
:func:`~estimator.estimation.kalman_kernels.source_digest`. A run saves numba's import and
first dispatch (~0.5 s). By default the builds go to the user's kernel cache
(:func:`replay.kernelcache.kernels_dir`); ``make`` puts them in the checkout's venv after the
install. Where no C compiler is found the build fails with a one-line note and the kernels are
compiled just in time (docs/ARCHITECTURE.md, *Compiled kernels*).

The signatures are those the estimator's calls compile to (one specialization per entry point,
tests/test_models_kernels_against_input_layouts.py): a short just-in-time run on an analytic
environment produces them, so that they are never written down twice.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

from estimator.dynamics import kernel_build
from replay import kernelcache


def _signatures() -> dict[str, object]:
    """The one compiled signature of each entry point, from a just-in-time run."""
    import numpy as np

    from estimator.astro.frames import rotvec_to_matrix
    from estimator.dynamics import models
    from estimator.estimation import kalman, kalman_kernels
    from simulator.analytic import circular_environment

    env = circular_environment("2020-01-01T00:00:00", 600.0, 10.0)
    model = models.MotionModel(models.ModelKind.SOLAR, 0.16, -0.45, 0.01)
    prm = np.zeros(model.n_params)
    g0, w0 = rotvec_to_matrix(np.array([0.1, 0.2, 0.3])), np.array([1e-3, -1e-3, 2e-3])
    models.flow(model, env, 0.0, 60.0, g0, w0, prm)
    models.angular_acceleration(model, env, np.arange(3), g0, w0, prm)
    t = np.arange(4) * 60.0
    h = np.einsum("ji,kj->ki", g0, kalman.field_at_grid(env, t))
    noise = kalman.NoiseSettings.paper_solar()
    p0 = np.diag([1e-4] * 3 + [1e-8] * 3 + [1e-14] * 3 + [1e4] * 3)
    filtered = kalman.ekf(model, env, t, h, kalman.Prior(g0, w0, prm, np.zeros(3), p0), noise)
    kalman.smooth(model, env, filtered, noise)
    out: dict[str, object] = {}
    for kernel in (*models.ENTRY_KERNELS, *kalman_kernels.ENTRY_KERNELS):
        (sig,) = kernel.nopython_signatures
        out[kernel.__name__] = sig
    return out


def _extensions() -> list[tuple[str, str, tuple]]:
    """(prefix, module name, entry points) of each extension, for the current source."""
    from estimator.dynamics import models
    from estimator.estimation import kalman_kernels as kk

    return [
        (kernel_build.AOT_PREFIX, kernel_build.module_name(), models.ENTRY_KERNELS),
        (kk.AOT_PREFIX, kk.AOT_PREFIX + kk.source_digest(), kk.ENTRY_KERNELS),
    ]


def _built(output_dir: Path) -> bool:
    """Whether ``output_dir`` holds builds of the current source (without importing them)."""
    os.environ[kernel_build.JIT_ENV] = "1"  # finding the names must not load the builds
    try:
        return all(any(output_dir.glob(name + ".*")) for _, name, _ in _extensions())
    finally:
        del os.environ[kernel_build.JIT_ENV]


def build(output_dir: Path) -> list[Path]:
    """Compile the kernels into ``output_dir`` (atomically: a temporary directory, then a
    rename) and remove the builds of other source there; returns the extensions' paths."""
    os.environ[kernel_build.JIT_ENV] = "1"  # the build itself compiles with numba
    from estimator.dynamics import models

    if models.AHEAD_OF_TIME:  # imported before this function set the variable
        raise RuntimeError("estimator.dynamics.models was imported before the build began")
    targets: list[Path] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending-deprecation notice
        from numba.pycc import CC

        signatures = _signatures()
        output_dir.mkdir(parents=True, exist_ok=True)
        for prefix, name, kernels in _extensions():
            with tempfile.TemporaryDirectory(dir=output_dir, prefix=".aot-") as tmp:
                cc = CC(name)
                cc.output_dir = tmp
                cc.target_cpu = "host"  # built where it runs, as numba's own JIT does
                cc.verbose = False
                for kernel in kernels:
                    cc.export(kernel.__name__, signatures[kernel.__name__])(kernel.py_func)
                cc.compile()
                (built,) = Path(tmp).glob(name + ".*")
                targets.append(output_dir / built.name)
                os.replace(built, targets[-1])
            for old in output_dir.glob(prefix + "*"):
                if not old.name.startswith(name):
                    if old.is_dir():
                        shutil.rmtree(old, ignore_errors=True)
                    else:
                        old.unlink(missing_ok=True)
    return targets


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--output-dir",
        type=Path,
        default=kernelcache.kernels_dir(),
        help=f"where the extensions go (default: the user's cache, {kernelcache.kernels_dir()})",
    )
    parser.add_argument(
        "--if-stale",
        action="store_true",
        help="build only when the output directory holds no build of the current source",
    )
    args = parser.parse_args(argv)
    if args.if_stale and _built(args.output_dir):
        return 0
    start = time.perf_counter()
    try:
        targets = build(args.output_dir)
    except Exception as exc:  # no C compiler, no distutils, a numba without pycc ...
        first = str(exc).strip().splitlines()[:1]
        print(
            f"note: the ahead-of-time build of the kernels failed ({type(exc).__name__}: "
            f"{' '.join(first)}); numba compiles them at the first run instead",
            file=sys.stderr,
        )
        return 1
    names = " and ".join(target.name for target in targets)
    print(f"built {names} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
