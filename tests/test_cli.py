"""``bpromp-jax --version``."""

import importlib.metadata

import bpromp_jax
from bpromp_jax import cli


def test_version_prints_the_installed_release_and_exits_0(capsys):
    assert cli.main(["--version"]) == 0
    installed = importlib.metadata.version("bpromp-jax")
    assert capsys.readouterr().out == f"bpromp-jax {installed}\n"
    assert installed == bpromp_jax.__version__  # pyproject.toml and the source agree
