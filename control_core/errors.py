"""Typed errors raised by the control core; the server maps them to HTTP status codes."""


class ControlCoreError(ValueError):
    """Base class of every error the core raises on bad input or an impossible state."""


class ConfigError(ControlCoreError):
    """An impossible configuration value (the message names the field and its unit)."""


class NonFiniteInput(ControlCoreError):
    """A NaN or infinite value where a finite number is required."""


class WorkspaceError(ControlCoreError):
    """A pose or a set of link lengths outside the platform's reachable set."""


class LinkLengthError(WorkspaceError):
    """A link length outside [min_length_cm, max_length_cm]."""


class ForwardKinematicsError(WorkspaceError):
    """Newton-Raphson forward kinematics did not converge."""


class SingularConfiguration(ControlCoreError):
    """The force matrix D is singular or too ill-conditioned to solve (cond(D) reported)."""

    def __init__(self, message: str, cond: float = float("inf")):
        super().__init__(message)
        self.cond = cond


class LoadMarginFault(ControlCoreError):
    """A link cannot push (p_s a_1 + f <= 0) or cannot pull (p_s a_2 - f <= 0) its load."""

    def __init__(self, message: str, link: int | None = None, margin: float = 0.0):
        super().__init__(message)
        self.link = link
        self.margin = margin


class TrajectoryError(ControlCoreError):
    """A malformed trajectory document. `index` is the sample index (or CSV line), `field` the
    offending field, both None when the error is about the document as a whole."""

    def __init__(self, message: str, index: int | None = None, field: str | None = None):
        super().__init__(message)
        self.index = index
        self.field = field


class PayloadError(ControlCoreError):
    """A malformed payload document."""
