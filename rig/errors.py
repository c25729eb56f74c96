"""One exception hierarchy for the rig (python-can style)."""

from __future__ import annotations


class RigError(Exception):
    """Base of every error the rig raises on purpose; the CLI prints it without a traceback."""

    exit_code = 1


class ConfigError(RigError):
    """A bad controller config, scenario, profile or plant parameter file (names the key)."""

    exit_code = 2


class InterfaceError(RigError):
    """A CAN interface that is missing, down, or not usable on this kernel."""


class ProcessError(RigError):
    """A process the rig started failed, hung or died."""


class AnalysisError(RigError):
    """Bad input to the frequency-domain analysis (J <= 0, zero denominator, non-finite value)."""

    exit_code = 2
