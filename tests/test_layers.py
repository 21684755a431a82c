"""The architecture as a test: imports parsed (not executed), so it runs in milliseconds.

One direction of dependency between the packages (server → policy → perception → workcell;
recordings used by all, using none), an order of layers inside each package, no import cycle
between modules (imports inside functions count: hiding an import in a function does not
break a cycle), no module of another package's private (underscored) module, folders of at
most ``MAX_MODULES`` modules, and no two modules of one name in different packages.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("server", "policy", "perception", "workcell", "recordings")
#: What each top-level package may import (besides itself).
ALLOWED = {
    "server": {"policy", "perception", "workcell", "recordings"},
    "policy": {"perception", "workcell", "recordings"},
    "perception": {"workcell", "recordings"},
    "workcell": {"recordings"},
    "recordings": set(),
}
#: Inside a package, lowest layer first: a module may import its own layer and those below.
#: A module not named falls in the layer of its longest listed prefix.
LAYERS = {
    "perception": [
        ("perception.errors", "perception.json_files", "perception.boxes"),
        ("perception.dataset",),
        ("perception.calibration",),
        ("perception.labelling",),
        ("perception.detector",),
        ("perception.localisation", "perception.offset_classifier"),
        ("perception.workflow",),
    ],
    "policy": [
        ("policy.method_names",),
        ("policy.task",),
        ("policy.skills",),
        ("policy.residual",),
        ("policy.experiments",),
    ],
    "server": [
        (
            "server.auth",
            "server.cli_options",
            "server.commands",
            "server.api_models",
            "server.job_process",
            "server.jobs",
            "server.guard",
            "server.strict_json",
        ),
        ("server.viewer",),
        ("server.live", "server.replay", "server.labelling"),
        ("server.app", "server.viser_proxy"),
        ("server.cli",),
        ("server.cli_reference",),
    ],
    "workcell": [
        ("workcell.errors", "workcell.maths"),
        ("workcell.task_geometry", "workcell.cameras", "workcell.meshes"),
        ("workcell.parts",),
        ("workcell.controller", "workcell.kinematics", "workcell.scene", "workcell.robot"),
        ("workcell.workcell", "workcell.variation", "workcell.probes", "workcell.snapshot"),
        ("workcell.recording",),
    ],
}
MAX_MODULES = 12
#: Each package's own exceptions live in its ``errors`` module (workcell's and perception's);
#: the one name that two packages share on purpose.
SHARED_NAMES = {"errors"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {
        _module_name(p): p
        for pkg in PACKAGES
        for p in sorted((ROOT / pkg).rglob("*.py"))
        if "__pycache__" not in p.parts
    }


def _resolve(name: str) -> str | None:
    """The project module an imported name denotes (``a.b.C`` → ``a.b`` when C is a class)."""
    while name and name not in modules():
        name = name.rpartition(".")[0]
    return name or None


@cache
def imports(module: str) -> frozenset[str]:
    """Project modules ``module`` imports, at any depth of its code."""
    tree = ast.parse(modules()[module].read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] in PACKAGES and (target := _resolve(name)) != module:
                found.add(target)
    return frozenset(found)


def _layer(module: str) -> int:
    layers = LAYERS.get(module.split(".")[0], [])
    best, index = -1, 0
    for i, prefixes in enumerate(layers):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, index = len(prefix), i
    if layers and best < 0 and module != module.split(".")[0]:
        pytest.fail(f"{module} is in no layer of tests/test_layers.py's LAYERS")
    return index


def test_packages_import_only_downwards() -> None:
    wrong = [
        f"{m} imports {t}"
        for m in modules()
        for t in imports(m)
        if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in ALLOWED[m.split(".")[0]]
    ]
    assert not wrong, "\n".join(wrong)


def test_layers_inside_a_package_import_only_downwards() -> None:
    wrong = [
        f"{m} (layer {_layer(m)}) imports {t} (layer {_layer(t)})"
        for m in modules()
        for t in imports(m)
        if t.split(".")[0] == m.split(".")[0] and "." in t and "." in m and _layer(t) > _layer(m)
    ]
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle() -> None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for t in sorted(imports(m)):
            if state.get(t) == 1:
                return path[path.index(t) :] + [t]
            if t not in state and (cycle := visit(t)):
                return cycle
        state[m] = 2
        path.pop()
        return None

    for m in sorted(modules()):
        if m not in state and (cycle := visit(m)):
            pytest.fail("import cycle: " + " → ".join(cycle))


def test_private_modules_stay_in_their_package() -> None:
    wrong = []
    for m in modules():
        for t in imports(m):
            parts = t.split(".")
            private = [i for i, part in enumerate(parts) if part.startswith("_")]
            if private and not m.startswith(".".join(parts[: private[0]]) + "."):
                wrong.append(f"{m} imports the private {t}")
    assert not wrong, "\n".join(wrong)


def test_folders_stay_small_and_module_names_unique() -> None:
    folders: dict[Path, list[str]] = {}
    for path in modules().values():
        if path.name != "__init__.py":
            folders.setdefault(path.parent, []).append(path.stem)
    big = {str(f.relative_to(ROOT)): len(v) for f, v in folders.items() if len(v) > MAX_MODULES}
    assert not big, f"folders of more than {MAX_MODULES} modules: {big}"
    seen: dict[str, list[str]] = {}
    for m, path in modules().items():
        if path.name != "__init__.py" and path.stem not in SHARED_NAMES:
            seen.setdefault(path.stem, []).append(m)
    twins = {name: ms for name, ms in seen.items() if len(ms) > 1}
    assert not twins, f"modules of one name in different packages: {twins}"


def test_the_rules_catch_what_they_forbid() -> None:
    """The checks find a violation when there is one (a test that cannot fail is none)."""
    assert _resolve("policy.skills.deployment.deploy") == "policy.skills.deployment"
    assert _layer("perception.workflow.detector_runs") > _layer("perception.detector.model")
    assert _layer("server.cli") > _layer("server.live.sim_loop")
    assert "perception.detector.model" in imports("perception.workflow.labelling_steps")
