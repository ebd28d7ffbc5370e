"""The layers import downwards only (read from the sources, nothing imported): the library never
imports envs/ or benchmarks/, envs/ never imports benchmarks/, and the functional core never
imports the estimators, the session or the CLI above it; and no modules of bpromp_jax/ and
envs/ import each other in a cycle (imports inside functions and under ``if TYPE_CHECKING:``
count: ``import_graph``)."""

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the estimator / application layer of the library; the functional core sits below it
FACADE = {"bayesian_promp", "mixture", "session", "cli", "experiment", "plotting"}
CORE = ["bgmm", "kmeans", "promp", "predictive", "entropy", "acquisition", "validation", "io"]


def imported_modules(path: Path) -> set[str]:
    """Dotted names of every module ``path`` imports (function-level imports included)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _sources(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


@pytest.mark.parametrize(
    "folder, forbidden", [("bpromp_jax", ("envs", "benchmarks")), ("envs", ("benchmarks",))]
)
def test_a_lower_package_never_imports_a_higher_one(folder, forbidden):
    bad = {
        str(p.relative_to(ROOT)): sorted(
            m for m in imported_modules(p) if m.split(".")[0] in forbidden
        )
        for p in _sources(folder)
    }
    assert not {k: v for k, v in bad.items() if v}


#: the library's modules and packages: ``bpromp_jax.<name>`` for any other name is an object
#: re-exported by ``bpromp_jax/__init__``, the facade itself
SUBMODULES = {p.stem for p in (ROOT / "bpromp_jax").glob("*.py")} | {
    p.parent.name for p in (ROOT / "bpromp_jax").glob("*/__init__.py")
}


def upward_imports(path: Path) -> list[str]:
    """What ``path`` imports from the facade: a facade module, an object of
    ``bpromp_jax/__init__`` (``from bpromp_jax import BayesianProMP``), or ``import bpromp_jax``."""
    tree = ast.parse(path.read_text())
    bare = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names} & {
        "bpromp_jax"
    }
    dotted = [m for m in imported_modules(path) if m.startswith("bpromp_jax.")]
    up = [m for m in dotted if m.split(".")[1] in FACADE or m.split(".")[1] not in SUBMODULES]
    return sorted(set(up) | bare)


def test_the_functional_core_never_imports_the_facade():
    files = [ROOT / "bpromp_jax" / f"{name}.py" for name in CORE]
    files += _sources("bpromp_jax/strategies")
    bad = {str(p.relative_to(ROOT)): upward_imports(p) for p in files}
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.parametrize(
    "source",
    [
        "def f():\n    from bpromp_jax.bayesian_promp import BayesianProMP\n",
        "from bpromp_jax import BayesianProMP\n",
        "from bpromp_jax import session\n",
        "import bpromp_jax\n",
        "import bpromp_jax.mixture as m\n",
    ],
)
def test_the_checker_sees_an_upward_import(tmp_path, source):
    """The rule can fail: each way of reaching the facade from a core module is caught."""
    p = tmp_path / "m.py"
    p.write_text(source)
    assert upward_imports(p)


def test_the_checker_lets_core_imports_pass(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("from bpromp_jax import predictive, validation\nimport bpromp_jax.bgmm as b\n")
    assert upward_imports(p) == []


# ---------------------------------------------------------------- no import cycles
#: the packages whose modules must import each other without a cycle
ACYCLIC = ("bpromp_jax", "envs")


def module_name(path: Path, root: Path = ROOT) -> str:
    """``bpromp_jax/strategies/_base.py`` -> ``bpromp_jax.strategies._base`` (a package's
    ``__init__.py`` is the package)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path = ROOT, packages: tuple[str, ...] = ACYCLIC) -> dict[str, set[str]]:
    """module -> the modules of ``packages`` it imports, read from every module's AST.

    Every import counts: at module level, inside functions and under ``if TYPE_CHECKING:``
    (an annotation-only import still ties the two modules' designs together). ``from a import
    b`` is an edge to the module ``a.b`` where there is one, else to ``a`` (an object of its
    ``__init__``); importing ``a.b`` is an edge to ``a.b`` alone, not to the package ``a``
    that Python runs first (every submodule would otherwise close a loop through
    ``a/__init__``). Relative imports resolve against the importing module.
    """
    files = [p for package in packages for p in sorted((root / package).rglob("*.py"))]
    paths = {module_name(p, root): p for p in files}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                for a in node.names:
                    targets.add(f"{base}.{a.name}" if f"{base}.{a.name}" in paths else base)
        graph[name] = {t for t in targets if t in paths and t != name}
    return graph


def import_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One cycle of ``graph`` (its modules in import order, the first repeated last), or []."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as e:
        return e.args[1]
    return []


def test_the_modules_import_each_other_without_a_cycle():
    assert import_cycle(import_graph()) == []


@pytest.mark.parametrize(
    "files",
    [
        {"a.py": "from pkg import b\n", "b.py": "def f():\n    from pkg.a import x\n"},
        {
            "a.py": "import typing\nif typing.TYPE_CHECKING:\n    from pkg.b import B\n",
            "b.py": "from pkg import c\n",
            "c.py": "import pkg.a\n",
        },
        {"a.py": "from . import b\n", "b.py": "from .a import x\n"},
        {"sub/__init__.py": "from pkg.sub.m import x\n", "sub/m.py": "from pkg.sub import y\n"},
    ],
)
def test_the_cycle_check_sees_a_cycle(tmp_path, files):
    """The check can fail: a cycle through a function-level, an annotation-only, a relative or
    a package ``__init__`` import is found, every module of ``files`` in it."""
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "__init__.py").write_text("")
    for name, text in files.items():
        (tmp_path / "pkg" / name).write_text(text)
    cycle = import_cycle(import_graph(tmp_path, ("pkg",)))
    assert cycle and cycle[0] == cycle[-1]
    assert set(cycle) == {module_name(tmp_path / "pkg" / name, tmp_path) for name in files}


def test_the_cycle_check_lets_a_layered_package_pass(tmp_path):
    (tmp_path / "pkg").mkdir()
    for name, text in {
        "__init__.py": "from pkg.a import x\n",
        "a.py": "from pkg import b\nimport pkg.b\n",  # no edge to pkg/__init__, which imports a
        "b.py": "import numpy\n",
    }.items():
        (tmp_path / "pkg" / name).write_text(text)
    assert import_cycle(import_graph(tmp_path, ("pkg",))) == []
