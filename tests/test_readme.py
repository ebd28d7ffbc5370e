"""The README's Python example runs as printed."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_fifteen_line_example_runs(capsys):
    text = README.read_text()
    section = text.split("## Fifteen lines", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 15
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    c_next = namespace["c_next"]
    assert c_next.shape == (2,) and np.all((c_next >= 0.05) & (c_next <= 1.0))
    # the next query is not one of the demonstrated contexts (they have low epistemic entropy)
    seen = namespace["contexts"][namespace["seen"]]
    assert np.min(np.linalg.norm(seen - c_next, axis=1)) > 0.1
    assert "[" in capsys.readouterr().out


def test_api_guide_vmapped_strategy_step_runs():
    """docs/api.md's 20-repetition snippet runs as printed and picks a sensible context."""
    text = (README.parent / "docs" / "api.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "docs/api.md", "exec"), namespace)
    index, scores, grid = (np.asarray(namespace[k]) for k in ("index", "scores", "grid"))
    R = namespace["R"]
    assert index.shape == (R,) and scores.shape == (R, len(grid))
    assert np.all(np.isfinite(scores))
    np.testing.assert_array_equal(index, np.argmax(scores, axis=1))
    # each repetition asks for a context far from its own 4 demonstrations
    seen = np.asarray(namespace["X"])[:, : namespace["n_demos"], 0]
    gap = np.min(np.abs(seen - grid[index, 0][:, None]), axis=1)
    assert np.all(gap > 0.05), gap


def test_docs_cite_tests_that_exist():
    """Every ``tests/<file>.py::<name>`` the documentation cites as evidence names a test that
    is defined in that file (renamed tests leave no dangling references)."""
    root = README.parent
    pages = [
        README,
        *root.glob("docs/*.md"),
        *root.glob("envs/*.md"),
        *root.glob("benchmarks/*.md"),
    ]
    cited = {
        m for page in pages for m in re.findall(r"tests/(test_\w+\.py)::(\w+)", page.read_text())
    }
    assert len(cited) > 3  # the pattern finds the citations
    missing = [
        f"{f}::{name}"
        for f, name in sorted(cited)
        if not re.search(rf"^def {name}\b", (root / "tests" / f).read_text(), re.M)
    ]
    assert not missing, missing
