"""``oracle``: answers from the simulator itself (``docs/protocols.md``, reference rows)."""

from adapters.oracle.adapter import OracleAdapter

__all__ = ["OracleAdapter"]
