"""The exception hierarchy of mocapclean.

Library code raises these; the CLI maps them to exit codes in one place
(:func:`mocapclean.cli.exit_code_for`). Messages are one line and name the file,
prim and frame concerned, so a farm log shows what went wrong without a traceback.

Exit codes
----------
0  success
1  bad input (:class:`InputError`) or a failure (:class:`MocapCleanError`)
2  usage error (click's own)
3  outputs written, but frames did not converge or QA thresholds were exceeded
   (:class:`QualityWarning` raised after writing)
"""

from __future__ import annotations


class MocapCleanError(Exception):
    """Base class: a failure of mocapclean that the CLI reports in one line (exit 1)."""

    exit_code = 1


class InputError(MocapCleanError):
    """Bad input: a missing, unreadable or malformed file, prim, frame or parameter."""


class MeshError(InputError):
    """A mesh that cannot be processed: bad topology, changing vertex counts, NaN points."""


class ConfigError(InputError):
    """A configuration file or option value that is unknown or out of range."""


class OutputError(MocapCleanError):
    """An output that cannot be written safely (e.g. it would overwrite an input)."""


class MissingExtraError(MocapCleanError):
    """An optional dependency (an extra of the package) is not installed."""

    def __init__(self, feature: str, extra: str, module: str):
        super().__init__(
            f"{feature} needs the optional package '{module}': install it with  pip install 'mocapclean[{extra}]'"
        )


class QualityWarning(MocapCleanError):
    """Outputs were written, but some frames did not converge or exceeded QA thresholds (exit 3)."""

    exit_code = 3
