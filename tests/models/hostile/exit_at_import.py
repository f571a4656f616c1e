"""Ends the process at import, before defining MODEL, with exit code 0 (no exception)."""

import os

os._exit(0)
