"""``copy-last``: repeats its input frame and ignores actions (``docs/protocols.md``, reference rows)."""

from adapters.copy_last.adapter import CopyLastAdapter

__all__ = ["CopyLastAdapter"]
