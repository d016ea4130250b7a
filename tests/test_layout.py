"""The package layout is the architecture: imports point one way, with no circles.

Layers, bottom to top (a module may import its own package and any package below it, never one
beside or above): errors/estimates → engine → identify, diagnosis → monitor → site → simulate →
commands/cli → the top-level ``shm`` API and ``python -m shm`` (``__main__``).
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "shm"
LAYERS = {"errors": 0, "estimates": 1, "engine": 2, "identify": 3, "diagnosis": 3,
          "monitor": 4, "site": 5, "simulate": 6, "commands": 7, "cli": 7, "": 8,
          "__main__": 9}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path) -> set[str]:
    """Every ``shm`` module ``path`` imports, at module level or inside a function."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "shm":
            for alias in node.names:  # 'from shm.engine import model' names a module
                full = f"{node.module}.{alias.name}"
                out.add(full if (PACKAGE / Path(*full.split(".")[1:])).with_suffix(".py")
                        .exists() else node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "shm"}
    return out


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


GRAPH = {module_name(p): imported(p) for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_package_is_placed_in_a_layer():
    assert {package_of(m) for m in GRAPH} <= set(LAYERS)


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_point_down(module):
    own = package_of(module)
    wrong = [d for d in GRAPH[module] if package_of(d) != own
             and LAYERS[package_of(d)] >= LAYERS[own]]
    assert not wrong, f"{module} imports {wrong}: beside or above its layer"


def test_no_import_circles():
    seen, done, circles = [], set(), []

    def visit(m):
        if m in done:
            return
        if m in seen:
            circles.append(seen[seen.index(m):] + [m])
            return
        seen.append(m)
        for d in GRAPH.get(m, ()):
            if d in GRAPH and d != "shm" and m != "shm":
                visit(d)
        seen.pop()
        done.add(m)

    for m in GRAPH:
        visit(m)
    assert not circles, " ; ".join(" → ".join(c) for c in circles)


@pytest.mark.parametrize("package", [p for p in LAYERS if p not in ("", "errors", "estimates",
                                                                    "cli", "__main__")])
def test_each_package_says_what_it_is_and_may_import(package):
    doc = importlib.import_module(f"shm.{package}").__doc__ or ""
    assert "May import" in doc, f"shm.{package}'s docstring does not say what it may import"


def test_the_public_api_loads_from_the_top():
    import shm

    for name in shm.__all__:
        assert getattr(shm, name) is not None, name
    with pytest.raises(AttributeError):
        shm.no_such_name  # noqa: B018


def test_the_readme_python_example_runs_as_written(capsys):
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python API"):]
    code = section[section.index("```python") + len("```python"):]
    code = code[:code.index("```")]
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.split("\n")
    alpha, gamma, success = printed[0].split()[:3]
    assert abs(float(alpha) + 0.25) < 1e-6 and abs(float(gamma) - 5.0) < 1e-5
    assert success == "True"


@pytest.mark.parametrize("package", ["engine", "identify", "diagnosis", "monitor", "site",
                                     "simulate", "commands"])
def test_the_architecture_page_names_every_module(package):
    """docs/ARCHITECTURE.md's table row of each package lists exactly its modules."""
    page = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    row = next(line for line in page.splitlines() if line.startswith(f"| `shm.{package}` |"))
    listed = set(row.rsplit("|", 2)[-2].replace("`", "").replace(" ", "").split(","))
    modules = {p.stem for p in (PACKAGE / package).glob("*.py") if p.stem != "__init__"}
    assert listed == modules, (sorted(modules - listed), sorted(listed - modules))
