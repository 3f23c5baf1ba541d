"""Error types. Every error a user can cause names what is wrong: the file, the field, the reason."""

from __future__ import annotations


class PerchlinkError(Exception):
    """Base class of every error perchlink raises on purpose (the CLI prints these without a traceback)."""


class InputError(PerchlinkError, ValueError):
    """Bad input data: a file, a field in it, or an argument."""

    def __init__(self, reason: str, *, file: object = None, field: str | None = None):
        self.file = str(file) if file is not None else None
        self.field = field
        self.reason = reason
        where = ""
        if self.file:
            where += f"{self.file}: "
        if field:
            where += f"field '{field}': "
        super().__init__(f"{where}{reason}")


class OutOfTableWarning(UserWarning):
    """A look-up left the aerodynamic table; the value was clamped to its edge."""
