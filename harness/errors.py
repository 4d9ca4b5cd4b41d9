"""Error types. Every message names the thing that is wrong and what was expected."""


class HarnessError(Exception):
    """Base class for errors the harness raises on bad input."""


class ConfigError(HarnessError, ValueError):
    """A configuration value (profile, CLI flag) is invalid."""


class UnknownNameError(HarnessError, KeyError):
    """A task, view, environment or policy name is not known."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class PlatformUnavailable(HarnessError):
    """A simulator platform's optional extra is not installed (the message carries the command that fixes it)."""


class DatasetError(HarnessError):
    """A dataset file is missing, truncated, corrupt or does not match its manifest."""


class CheckpointError(HarnessError):
    """A checkpoint is missing, corrupt, or was written by an incompatible version of its adapter."""


class RolloutFileError(HarnessError):
    """A rollout file that results.json lists (``rollouts/<model>/<rollout>.npz``) is missing or malformed."""


def did_you_mean(name: str, choices, kind: str) -> UnknownNameError:
    """Build an ``UnknownNameError`` with close matches, e.g. ``Unknown task 'pick-plac'. Did you mean: pick-place-v3?``"""
    choices = sorted(choices)
    return UnknownNameError(f"Unknown {kind} {name!r}.{close_matches(name, choices)} Known: {', '.join(choices)}")


def close_matches(name: str, choices) -> str:
    """`` Did you mean: a, b?`` for the choices close to ``name``, or "" when none is."""
    import difflib

    close = difflib.get_close_matches(name, sorted(choices), n=3, cutoff=0.5)
    return f" Did you mean: {', '.join(close)}?" if close else ""
