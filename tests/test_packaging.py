"""An installed cm4rasse has its dashboard: the wheel built from the tracked files holds every
page and script of ``web_assets/`` (ES modules, all served) and the package data the code
loads (built-in tasks and scenes, the frozen thresholds)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = (
    "policy/task/tasks/peg.json",
    "policy/experiments/frozen_thresholds.json",
    "workcell/parts/gear.json",
)


def _tracked() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.splitlines()


def test_the_wheel_ships_the_dashboard_and_the_package_data(tmp_path) -> None:
    tree = tmp_path / "src"
    tracked = _tracked()
    for name in tracked:  # a copy of the checkout: the build writes nothing into the repository
        (tree / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, tree / name)
    build = "from setuptools import build_meta as b; print(b.build_wheel('dist'))"
    done = subprocess.run(
        [sys.executable, "-c", build], cwd=tree, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = (tree / "dist").glob("cm4rasse-*.whl")
    shipped = set(zipfile.ZipFile(wheel).namelist())
    assets = {n for n in tracked if n.startswith("web_assets/")}
    assert {"web_assets/index.html", "web_assets/label.html", "web_assets/common.js"} <= assets
    assert assets <= shipped, f"not in the wheel: {sorted(assets - shipped)}"
    assert set(DATA) <= shipped
    assert not any(n.startswith(("tests/", "bench/")) for n in shipped)
