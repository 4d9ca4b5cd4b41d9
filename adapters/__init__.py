"""World-model adapters, one sub-package each: ``dworldeval/`` (the paper's model, trained by the harness) and
the two reference rows every table carries, ``oracle/`` (the simulator itself) and ``copy_last/`` (registered
as ``copy-last``: no dynamics).

The interface is ``harness.world_model.WorldModel``; the harness finds these through its registry
(``harness.models.ADAPTERS``), never by importing them, and third-party adapters through the entry-point group
``harness.adapters``.
"""
