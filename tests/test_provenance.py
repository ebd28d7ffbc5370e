"""benchmarks/provenance.py: the releases and device a benchmark report records."""

from __future__ import annotations

import json

import jax
import mujoco
import numpy as np
import sklearn

from benchmarks import provenance


def test_versions_are_the_imported_releases_and_absent_packages_are_left_out(monkeypatch):
    got = provenance.versions()
    assert got["jax"] == jax.__version__ and got["mujoco"] == mujoco.__version__
    assert got["numpy"] == np.__version__ and got["scikit_learn"] == sklearn.__version__
    monkeypatch.setattr(provenance, "DISTRIBUTIONS", ("numpy", "no-such-distribution-xyz"))
    assert set(provenance.versions()) == {"python", "bpromp_jax", "numpy"}


def test_emit_prints_and_writes_the_same_report(tmp_path, capsys):
    report = {"device": provenance.device(), "rows": [1.5, 2]}
    assert report["device"]["platform"] == jax.devices()[0].platform
    out = tmp_path / "sub" / "report.json"
    provenance.emit(report, out)
    assert json.loads(out.read_text()) == report == json.loads(capsys.readouterr().out)
    assert not list(out.parent.glob(".*tmp"))  # the atomic write left no temporary file


def test_cpu_reads_the_model_and_vector_extensions(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nmodel name\t: AMD EPYC 9B14\nflags\t\t: fpu sse avx fma avx2 sha_ni\n\n"
        "processor\t: 1\nmodel name\t: AMD EPYC 9B14\nflags\t\t: fpu sse avx fma avx2 sha_ni\n"
    )
    assert provenance.cpu(info) == {"model": "AMD EPYC 9B14", "isa": ["avx", "avx2", "fma"]}
    unknown = provenance.cpu(tmp_path / "missing")
    assert unknown["isa"] is None and isinstance(unknown["model"], str)
    assert provenance.device()["host_cpu"] == provenance.cpu()
