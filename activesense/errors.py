"""The errors of ActiveSense: one base, subclasses that carry the offending values.

Every error a user can cause by what they ask for (a scenario key, a session option, a flag of
the command line) is an :class:`ActiveSenseError`; the ``activesense`` command prints its
message and exits 2, before any folder is made or any process starts. Each subclass keeps the
values it names as attributes, so that a caller can tell the cases apart without parsing the
message (the pattern of ``mcap/exceptions.py`` in foxglove/mcap). They are also
:class:`ValueError`\\ s: a bad value is what they are, and ``except ValueError`` keeps working.

References: none (the runtime's own interface, not the dissertation's).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ActiveSenseError", "OptionError", "ScenarioError"]

#: ``value`` of an error raised without one (a key that is unknown, a file that is missing)
NO_VALUE = object()


def _shown(value) -> str:
    return repr(value) if isinstance(value, str | Path) else str(value)


class ActiveSenseError(ValueError):
    """Base of the errors a user's input causes (exit code 2 on the command line)."""


class ScenarioError(ActiveSenseError):
    """A scenario key that is unknown or whose value is bad.

    Parameters
    ----------
    key : str
        The key's dotted path (``robots.count``), ``<scenario>`` for the file as a whole, or
        the option that overrode it (``--session``).
    problem : str
        What is wrong, as the message shows it (it usually quotes the value).
    value : object, optional
        The offending value, when there is one (:data:`NO_VALUE` otherwise).
    """

    def __init__(self, key: str, problem: str, value=NO_VALUE):
        super().__init__(f"scenario key '{key}': {problem}")
        self.key, self.problem, self.value = key, problem, value

    @property
    def field(self) -> str:
        """The key (``ScenarioError.key``), under the name the other errors use."""
        return self.key


class OptionError(ActiveSenseError):
    """An option of a session (:class:`launch_scripts.launcher.SessionOptions`) or a flag of
    the command line whose value cannot be run with.

    Parameters
    ----------
    option : str
        The option's name (``steps``) or the flag as typed (``--lease-ms``).
    value : object
        The bad value.
    expected : str
        What was expected instead, or what is wrong with it.
    message : str, optional
        The message, when the default ``OPTION VALUE: EXPECTED`` does not say it well (two
        options that conflict).
    """

    def __init__(self, option: str, value, expected: str, message: str | None = None):
        super().__init__(message or f"{option} {_shown(value)}: {expected}")
        self.option, self.value, self.expected = option, value, expected
        self.message = message

    @property
    def field(self) -> str:
        return self.option
