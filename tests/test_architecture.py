"""The layout of docs/architecture.md, checked on the source: who may import whom.

- the arrows between the four packages;
- the rooms inside ``rig/``, each importing only the rooms below it;
- no import cycle between modules, imports inside functions included;
- no first-party import inside a function (lazy imports are for optional heavy or hardware
  dependencies only: nidaqmx, dask, matplotlib);
- no module imports a private name from another module;
- documentation and docstrings point only at files in the repository.
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rig", "drivers", "controllers", "sim_backend")
OURS = {*PACKAGES, "tests"}
ALLOWED = {
    "controllers": {"controllers"},
    "drivers": {"drivers"},
    "sim_backend": {"sim_backend", "drivers"},
    "rig": {"rig", "drivers", "controllers", "sim_backend"},
}
#: The rooms of rig/, bottom first: a module imports only from its own room or a lower one.
#: ``rig`` itself holds the config, the errors and the file helpers (and the runpy aliases
#: rig/bench.py, rig/fit.py, rig/supervisor.py, which import nothing of ours).
ROOMS = ("rig", "rig.log", "rig.run", "rig.analysis", "rig.studies", "rig.cli")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


SOURCES = {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _resolve(name: str) -> str | None:
    """The longest module of ours that ``name`` names or lies inside."""
    while name:
        if name in SOURCES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str) -> list[tuple[int, str, bool]]:
    """``(line, imported module of ours, inside a function?)`` for every import in ``module``."""
    path = SOURCES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            names = [f"{stem}.{a.name}" for a in node.names] + [stem]
        else:
            continue
        targets = {t for t in map(_resolve, names) if t and t != module}
        # "from pkg import name" names a submodule or an attribute: keep the most specific
        targets = {t for t in targets if not any(o.startswith(t + ".") for o in targets)} or targets
        up = parents.get(node)
        while up is not None and not isinstance(up, (ast.FunctionDef, ast.AsyncFunctionDef)):
            up = parents.get(up)
        found += [(node.lineno, t, up is not None) for t in sorted(targets)]
    return found


def _imported_packages(path: Path) -> set[str]:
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
        bad = _imported_packages(path) - ALLOWED[package]
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)


def room_of(module: str) -> str:
    return max((r for r in ROOMS if module == r or module.startswith(r + ".")), key=len)


def test_the_rooms_of_rig_import_only_downward():
    offenders = []
    for module in SOURCES:
        if not module.startswith("rig"):
            continue
        mine = ROOMS.index(room_of(module))
        for line, target, _ in imports_of(module):
            if target.startswith("rig") and ROOMS.index(room_of(target)) > mine:
                offenders.append(f"{module}:{line} ({room_of(module)}) imports {target} ({room_of(target)})")
    assert not offenders, "\n".join(offenders)


def test_no_import_cycle_between_modules():
    edges = {m: {t for _, t, _ in imports_of(m)} for m in SOURCES}
    # a package's __init__ may name its own children: that is not a cycle between modules
    edges = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in edges.items()}
    state: dict[str, int] = {}  # 1 on the path, 2 done
    cycles = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        path.append(m)
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycles.append(" -> ".join(path[path.index(t):] + [t]))
            elif t not in state:
                visit(t, path)
        path.pop()
        state[m] = 2

    for m in sorted(SOURCES):
        if m not in state:
            visit(m, [])
    assert not cycles, "\n".join(cycles)


def test_no_first_party_import_inside_a_function():
    offenders = [f"{SOURCES[m].relative_to(ROOT)}:{line} imports {target}"
                 for m in SOURCES for line, target, inside in imports_of(m) if inside]
    assert not offenders, "\n".join(offenders)


def test_the_runpy_aliases_import_nothing_of_ours():
    """``python -m rig.bench`` / ``rig.fit`` / ``rig.supervisor`` stay as aliases of the studies."""
    for name in ("rig.bench", "rig.fit", "rig.supervisor"):
        assert name in SOURCES and imports_of(name) == [], name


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


def test_documentation_points_only_into_the_repository():
    """A clone has README.md, docs/ and the packages, nothing beside them: no link leaves it."""
    outside = re.compile(r"\.\./shared|/work/shared|(?<![\w/-])seed/")
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    files += [p for pkg in PACKAGES for ext in ("*.py", "*.yaml") for p in sorted((ROOT / pkg).rglob(ext))]
    bad = [f"{p.relative_to(ROOT)}:{n}" for p in files
           for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if outside.search(line)]
    assert not bad, "\n".join(bad)
    # relative markdown links resolve to files of the repository
    link = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
    dead = []
    for p in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for target in link.findall(p.read_text(encoding="utf-8")):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (p.parent / target).exists():
                dead.append(f"{p.relative_to(ROOT)} -> {target}")
    assert not dead, "\n".join(dead)


def test_no_private_name_is_imported_from_another_module():
    """A leading underscore means "this module's own": no module of ours imports one from another
    (``from rig.log.reader import _fail``) or reaches into an imported module for one."""
    offenders = []
    for module, path in SOURCES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        offenders.append(f"{module}:{node.lineno} imports {node.module}.{a.name}")
                    if f"{node.module}.{a.name}" in SOURCES:
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] in PACKAGES:
                        aliases[a.asname or a.name] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and isinstance(node.value, ast.Name) and node.value.id in aliases):
                offenders.append(f"{module}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    assert not offenders, "\n".join(offenders)


def test_the_cli_starts_without_the_compiled_plant():
    """``rig --help`` imports every room at module level, but not numba or scipy: the plant, the
    laws' filters and the backends are loaded by name (the registry) when a run asks for them."""
    import subprocess
    import sys

    code = "import sys, rig.cli.main; print(sorted(m for m in ('numba', 'scipy', 'nidaqmx', 'dask') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
