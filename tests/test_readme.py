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
