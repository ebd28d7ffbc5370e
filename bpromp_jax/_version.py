"""The library's version (pyproject.toml's), in a module that imports nothing. The modules that
record it in their files take it from here rather than from the package's ``__init__``, which
imports them: no import back to ``__init__``, and the name is defined even while ``__init__``
is still running (Python runs it before any submodule, this one included)."""

__version__ = "0.1.0"
