"""The packages are layered: registration/ imports neither odom/ nor mapping/, and mapping/ does
not import odom/ (every import statement, at module level or inside a function)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {"registration": ("odom", "mapping"), "mapping": ("odom",)}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def upward_imports(package: str) -> list[str]:
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, module in imported_modules(path):
            if module.split(".")[0] in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    return bad


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_upward_imports(package):
    assert upward_imports(package) == []


def test_the_check_sees_function_level_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import numpy\n\ndef g():\n    from odom.errors import ConfigError\n    import mapping.noise\n")
    assert [m for _, m in imported_modules(f)] == ["numpy", "odom.errors", "mapping.noise"]


def test_tools_are_console_scripts_without_path_hacks():
    """Every tool has a `cli` entry point in pyproject.toml and none edits sys.path."""
    import tomllib

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    tools = sorted(p.stem for p in (REPO / "tools").glob("*.py") if not p.stem.startswith("_"))
    assert sorted(v.split(":")[0].removeprefix("tools.") for v in scripts.values()) == tools
    assert all(v.endswith(":cli") for v in scripts.values())
    for p in sorted((REPO / "tools").glob("*.py")):
        assert "sys.path" not in p.read_text(), p.name
