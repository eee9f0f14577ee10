"""The GP package's exception type."""

from __future__ import annotations

from festgp.errors import FestgpError


class GPError(FestgpError, ValueError):
    """Bad GP input or file: too few usable rows, a failed factorisation, a GP file from another
    feature set or format version. The message says what was expected and what was found."""
