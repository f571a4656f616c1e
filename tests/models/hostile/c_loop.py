"""Never returns from C at import: no Python-level alarm is ever handled here."""

import itertools

sum(itertools.repeat(0))
