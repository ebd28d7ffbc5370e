"""The BGMM demonstration (benchmarks/demo_bgmm.py) runs end to end (small sizes) and writes
well-formed results and figures."""

import json

import pytest

from benchmarks import demo_bgmm


def test_demo_writes_results_and_figures(tmp_path, x64):
    out = demo_bgmm.main(["--out", str(tmp_path / "demo"), "--n-demos", "25", "--repetitions", "4"])
    results = json.loads((out / "results.json").read_text())
    assert results["dtype"] == "float64"
    for name, err in results["parity"]["max_relative_difference"].items():
        assert err < 1e-8, name
    assert len(results["batched"]["sizes"]) == 4
    for suffix in (".png", ".pdf"):
        assert (out / f"bgmm{suffix}").stat().st_size > 1000


def test_demo_rejects_an_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(SystemExit):
        demo_bgmm.main(["--out", str(blocker / "sub")])
