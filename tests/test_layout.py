"""The library's layout holds: who may import whom, no private names across modules, no cycles."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Package name -> folder, as pyproject.toml installs them; recipes and benchmarks run as modules
# of the repository root.
PACKAGES = {
    "torchrl_airl": ROOT / "torchrl_airl",
    "tactile_airl_envs": ROOT / "envs",
    "recipes": ROOT / "recipes",
}


def module_name(path: Path) -> str:
    for package, folder in PACKAGES.items():
        if folder in path.parents or path.parent == folder:
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            return ".".join((package, *parts))
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def project_files() -> list[Path]:
    files = [p for folder in PACKAGES.values() for p in folder.rglob("*.py")]
    files += [*(ROOT / "tests").glob("*.py"), *(ROOT / "benchmarks").glob("*.py")]
    return sorted(p for p in files if "__pycache__" not in p.parts)


def imports(path: Path) -> list[tuple[str, list[str], int]]:
    """``(module, names, line)`` of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    own = module_name(path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.append((base, [alias.name for alias in node.names], node.lineno))
    return out


def is_project(module: str) -> bool:
    return module.split(".")[0] in PACKAGES


def test_no_private_name_is_imported_across_modules():
    offences = [
        f"{path.relative_to(ROOT)}:{line} imports {name} from {module}"
        for path in project_files()
        for module, names, line in imports(path)
        if is_project(module)
        for name in names
        if name.startswith("_") and not name.startswith("__")
    ]
    assert not offences, "\n".join(offences)


def test_the_library_never_imports_the_tasks_or_the_recipes():
    offences = [
        f"{path.relative_to(ROOT)}:{line} imports {module}"
        for path in (ROOT / "torchrl_airl").rglob("*.py")
        for module, _, line in imports(path)
        if module.split(".")[0] in ("tactile_airl_envs", "recipes", "envs")
    ]
    assert not offences, "\n".join(offences)


def test_the_models_know_nothing_of_the_feef_and_the_planner_binds_it():
    models = (ROOT / "torchrl_airl" / "modules").rglob("*.py")
    offences = [
        f"{path.relative_to(ROOT)}:{line} imports {module}"
        for path in models
        for module, _, line in imports(path)
        if module.startswith(("torchrl_airl.feef", "torchrl_airl.planners"))
    ]
    assert not offences, "\n".join(offences)
    planner = ROOT / "torchrl_airl" / "planners" / "feef_planner.py"
    assert any(m == "torchrl_airl.feef" for m, _, _ in imports(planner))


def library_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    names = {module_name(p) for p in (ROOT / "torchrl_airl").rglob("*.py")}
    for path in (ROOT / "torchrl_airl").rglob("*.py"):
        edges = set()
        for module, imported, _ in imports(path):
            if not module.startswith("torchrl_airl"):
                continue
            # ``from package import submodule`` imports the submodule too.
            targets = [f"{module}.{n}" for n in imported if f"{module}.{n}" in names]
            edges.update(targets or [module])
        graph[module_name(path)] = edges & names
    return graph


def test_the_library_has_no_import_cycle():
    graph = library_graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if nxt == node:
                continue
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt) :] + [nxt] if nxt in path else [node, nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for start in sorted(graph):
        if start not in state:
            visit(start, [start])


def test_every_library_package_is_installed():
    # setuptools installs only the packages pyproject.toml lists: a new subpackage left out of
    # it imports from a checkout but not from a wheel.
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {module_name(p) for p in (ROOT / "torchrl_airl").rglob("__init__.py")}
    assert found <= listed, f"missing from pyproject.toml's packages: {sorted(found - listed)}"


# docs/architecture.md, "Who may import whom": package -> what it never imports.
FORBIDDEN = {
    "torchrl_airl.modules": (
        "torchrl_airl.feef",
        "torchrl_airl.planners",
        "torchrl_airl.objectives",
        "torchrl_airl.trainers",
        "torchrl_airl.envs",
    ),
    "torchrl_airl.feef": (
        "torchrl_airl.planners",
        "torchrl_airl.objectives",
        "torchrl_airl.trainers",
    ),
    "torchrl_airl.planners": ("torchrl_airl.objectives", "torchrl_airl.trainers"),
    "torchrl_airl.objectives": ("torchrl_airl.feef", "torchrl_airl.planners"),
    "torchrl_airl.trainers": ("torchrl_airl.feef", "torchrl_airl.planners"),
    "torchrl_airl.envs": ("torchrl_airl.planners",),
    "torchrl_airl.checks": ("torchrl_airl.",),
    "tactile_airl_envs": ("recipes",),
}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_each_package_keeps_to_its_imports(package):
    files = [p for p in project_files() if module_name(p).startswith(package)]
    assert files, package
    offences = [
        f"{path.relative_to(ROOT)}:{line} imports {module}"
        for path in files
        for module, _, line in imports(path)
        if any(
            module == f or module.startswith(f if f.endswith(".") else f + ".")
            for f in FORBIDDEN[package]
        )
        and not module.startswith(package)
    ]
    assert not offences, "\n".join(offences)
