"""The version of hipfrac (its own module, so that any module can name it without importing the public face)."""

__all__ = ["__version__"]

__version__ = "0.1.0"
