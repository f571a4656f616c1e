"""Raises at import, at line 5 (the test checks the line is named)."""

WHEELS = 3

raise ValueError("the inertia table is missing")
