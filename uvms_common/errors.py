"""Project exceptions.

Every exception raised on bad input names the thing that was bad: the
argument, the mission file and key, the bus variable and its source.
"""

from __future__ import annotations


class UvmsError(Exception):
    """Base class of every error uvms raises on purpose."""


class ArgumentError(UvmsError, ValueError):
    """A function argument has the wrong shape, type or value.

    The message always starts with the argument's name.
    """


class ShapeError(ArgumentError):
    """An array argument has the wrong shape."""


class NonFiniteError(ArgumentError):
    """An array argument holds NaN or inf."""


class ConfigError(UvmsError):
    """A mission file or an app configuration is invalid.

    Parameters
    ----------
    message : str
        What is wrong.
    file : str, optional
        The mission file.
    line : int, optional
        1-based line in ``file``.
    key : str, optional
        Dotted key, e.g. ``processes[2].config.app_tick``.
    """

    def __init__(self, message: str, *, file: str | None = None,
                 line: int | None = None, key: str | None = None):
        self.file, self.line, self.key, self.reason = file, line, key, message
        where = ""
        if file:
            where = f"{file}:{line}: " if line else f"{file}: "
        if key:
            where += f"{key}: "
        super().__init__(where + message)


class MessageError(UvmsError):
    """A bus payload was rejected (schema, type, NaN, size)."""

    def __init__(self, message: str, *, variable: str | None = None,
                 source: str | None = None):
        self.variable, self.source, self.reason = variable, source, message
        who = ""
        if variable:
            who += f"{variable}"
        if source:
            who += f" from {source}"
        super().__init__(f"{who}: {message}" if who else message)


class TypeConflictError(MessageError):
    """A variable was written with a type other than the one of its first write."""
