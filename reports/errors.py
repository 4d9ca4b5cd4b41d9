"""The report generator's error type."""

from harness.errors import HarnessError


class ReportError(HarnessError):
    """A run directory the report cannot be built from (a listed rollout file missing or malformed, ...)."""
