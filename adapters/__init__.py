"""World-model adapters (dWorldEval and the reimplemented baselines), one sub-package each.

The adapter interface and the registry arrive with the suites (issue 3); this package holds their
implementations, one folder per model: ``worldeval/``, ``worldgym/``, ``ctrlworld/``, ``dworldeval/``.
"""
