"""The layers import downwards only (read from the sources, nothing imported): the library never
imports envs/ or benchmarks/, envs/ never imports benchmarks/, and the functional core never
imports the estimators, the session or the CLI above it."""

import ast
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
