"""The library's version (pyproject.toml's), in a module of its own: the modules that record it
in their files import it without importing the package's ``__init__``, which imports them."""

__version__ = "0.1.0"
