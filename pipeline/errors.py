"""Errors that the CLI turns into exit codes without a traceback."""
from __future__ import annotations


class SylvaError(Exception):
    """An error Sylva can explain. exit_code is what the CLI returns."""

    exit_code = 1


class InputError(SylvaError):
    """Bad input or usage: a missing or broken file, a bad value, a bad spec.

    The message names the prim, attribute or file at fault.
    """

    exit_code = 2
