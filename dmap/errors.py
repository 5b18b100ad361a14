"""Exceptions with one-line, actionable messages.

Every error a user can cause (bad input, bad configuration, untrusted model files, numerical
failure) derives from :class:`DmapError`; the console scripts print ``str(error)`` on one line and
exit non-zero, without a traceback.
"""

from __future__ import annotations


class DmapError(Exception):
    """Base class of errors caused by input or configuration rather than by a bug."""

    exit_code = 1


class InputError(DmapError, ValueError):
    """An input (image, mask, array, file) is missing, unreadable or malformed."""


class ConfigError(DmapError, ValueError):
    """The configuration is invalid: unknown plugin, wrong type, missing required value."""

    exit_code = 2


class UnknownComponentError(ConfigError, KeyError):
    """A (stage, name) pair is not registered."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class PluginError(ConfigError):
    """A plugin's component does not satisfy its stage's protocol (a missing or incompatible method)."""


class ModelFileError(DmapError):
    """A model file (weights, ONNX graph) does not match what the plugin expects."""


class NumericalError(DmapError, FloatingPointError):
    """NaN or infinity appeared during an optimisation or a sampler."""
