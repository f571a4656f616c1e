"""User-facing errors."""

__all__ = ["BhqError"]


class BhqError(Exception):
    """A user-facing error: one line, exit code 2."""
