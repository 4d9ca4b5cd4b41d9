"""``oracle``: answers from the simulator itself (DESIGN.md, reference rows)."""

from adapters.oracle.adapter import OracleAdapter

__all__ = ["OracleAdapter"]
