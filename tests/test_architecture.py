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


def test_the_functional_core_never_imports_the_facade():
    files = [ROOT / "bpromp_jax" / f"{name}.py" for name in CORE]
    files += _sources("bpromp_jax/strategies")
    bad = {}
    for p in files:
        up = sorted(
            m
            for m in imported_modules(p)
            if m.startswith("bpromp_jax.") and m.split(".")[1] in FACADE
        )
        if up:
            bad[str(p.relative_to(ROOT))] = up
    assert not bad


def test_the_checker_sees_an_upward_import(tmp_path):
    """The rule can fail: a core module importing the estimator is caught."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from bpromp_jax.bayesian_promp import BayesianProMP\n")
    assert "bpromp_jax.bayesian_promp" in imported_modules(p)
