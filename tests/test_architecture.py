"""The arrows of docs/architecture.md, checked on the source: who may import whom."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"rig", "drivers", "controllers", "sim_backend", "tests"}
ALLOWED = {
    "controllers": {"controllers"},
    "drivers": {"drivers"},
    "sim_backend": {"sim_backend", "drivers"},
    "rig": {"rig", "drivers", "controllers", "sim_backend"},
}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_follow_the_arrows(package):
    offenders = []
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = imported_packages(path) - ALLOWED[package]
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)


def test_no_code_execution_from_data():
    """Configs and logs are data: no pickle, no eval, no unsafe YAML anywhere in the packages."""
    bad = []
    for package in ALLOWED:
        for path in (ROOT / package).rglob("*.py"):
            text = path.read_text()
            for needle in ("pickle", "yaml.load(", "yaml.unsafe_load", "eval(", "exec("):
                if needle in text:
                    bad.append(f"{path.relative_to(ROOT)}: {needle}")
    assert not bad, bad
