"""``bpromp-jax --version`` and ``init --strategy``."""

import importlib.metadata
import tomllib
from pathlib import Path

import bpromp_jax
from bpromp_jax import cli


def test_version_prints_the_release_and_exits_0(capsys):
    assert cli.main(["--version"]) == 0
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    release = pyproject["project"]["version"]
    assert capsys.readouterr().out == f"bpromp-jax {release}\n"
    # the source, pyproject.toml and the installed distribution agree
    assert bpromp_jax.__version__ == release == importlib.metadata.version("bpromp-jax")


def test_init_takes_a_strategy_by_name_or_import_path(tmp_path, capsys):
    base = ["init", "--contexts", "fill", "--bounds", "0", "1", "--dims", "x"]
    assert cli.main([*base[:1], str(tmp_path / "a"), *base[1:], "--strategy", "gp"]) == 0
    from bpromp_jax.session import TeachingSession

    session = TeachingSession.open(tmp_path / "a")
    assert session.estimator().strategy == "gp"
    path = "tests.user_strategy:FarthestContext"
    assert cli.main([*base[:1], str(tmp_path / "b"), *base[1:], "--strategy", path]) == 0
    assert TeachingSession.open(tmp_path / "b").estimator().strategy == path
    capsys.readouterr()
    bad = [*base[:1], str(tmp_path / "c"), *base[1:], "--strategy", "tests.nowhere:Nothing"]
    assert cli.main(bad) == 1
    err = capsys.readouterr().err
    assert err.startswith("bpromp-jax init: error: cannot import 'tests.nowhere'")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "c" / "session.json").exists()
