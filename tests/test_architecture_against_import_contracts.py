"""The package layering (docs/ARCHITECTURE.md) against the import-linter contracts of
pyproject.toml: every contract is kept by the tree, and a throwaway violation in a copy of the
tree is reported (so the check can fail)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
PACKAGES = ("estimator", "simulator", "replay")


def _contracts() -> list[str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [c["name"] for c in config["tool"]["importlinter"]["contracts"]]


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root), "NO_COLOR": "1", "COLUMNS": "300"}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--config", str(root / "pyproject.toml")],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _copy_tree(dest: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def test_every_contract_is_kept():
    names = _contracts()
    assert len(names) >= 6
    result = _lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"Contracts: {len(names)} kept, 0 broken" in result.stdout


@pytest.mark.parametrize(
    ("module", "violation", "contract"),
    [
        (
            "estimator/astro/constants.py",
            "import estimator.environment.gravity",
            "estimator layers",
        ),
        ("estimator/dynamics/models.py", "import replay.formats.errors", "numerics only"),
        ("simulator/simulate.py", "import estimator.dynamics.microaccel", "truth simulator"),
        ("replay/formats/errors.py", "import replay.viz.scene", "file formats"),
        ("replay/mcapfile/flight.py", "import replay.formats.errors", "MCAP container does"),
        ("replay/mcapfile/codec.py", "import estimator.estimation.lsq", "never run the estimator"),
        ("replay/formats/times.py", "import replay.mcapfile.flight", "do not depend on the MCAP"),
    ],
)
def test_a_violation_in_a_copy_is_reported(tmp_path, module, violation, contract):
    root = _copy_tree(tmp_path)
    path = root / module
    path.write_text(path.read_text() + f"\n{violation}  # throwaway violation\n")
    result = _lint_imports(root)
    assert result.returncode != 0
    assert "kept, 0 broken" not in result.stdout, result.stdout
    report = result.stdout.split("Broken contracts", 1)[1]
    assert contract in report and violation.split()[1] in report, result.stdout
