"""The dependency direction of DESIGN.md, enforced on the source: every import statement is checked."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports inside functions included)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _violations(files, forbidden: tuple[str, ...]) -> list[str]:
    out = []
    for f in files:
        for name in _imports(f):
            if any(name == p or name.startswith(p + ".") for p in forbidden):
                out.append(f"{f.relative_to(ROOT)} imports {name}")
    return out


def test_contracts_import_nothing_of_the_project():
    assert _violations([ROOT / "twin" / "contracts.py"], ("twin", "policies")) == []


def test_twin_never_imports_policies_outside_the_cli():
    files = [f for f in _files("twin") if f.name != "cli.py" and "cli" not in f.relative_to(ROOT).parts[1:2]]
    assert _violations(files, ("policies",)) == []


@pytest.mark.parametrize("package", ["policies", "twin/perception", "twin/navstate.py", "twin/episode.py"])
def test_policies_and_perception_never_import_mujoco_or_the_world(package):
    path = ROOT / package
    files = [path] if path.suffix == ".py" else _files(package)
    assert _violations(files, ("mujoco", "dm_control", "twin.world", "twin.sensors")) == []
