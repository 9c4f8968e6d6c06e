"""The error a configuration's ``validate`` raises, carrying the field it concerns."""

from __future__ import annotations


class ConfigError(ValueError):
    """A refused configuration value: ``field`` names it ("LoopConfig.estimator"), the message what was expected.

    A ValueError, so ``except ValueError`` catches it; the command line maps the
    field to the option it came from instead of reading the message.
    """

    def __init__(self, field: str, message: str):
        super().__init__(f"{field} = {message}")
        self.field = field
