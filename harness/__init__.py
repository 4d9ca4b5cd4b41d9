"""Benchmark harness for robot world models used as policy evaluators.

Implements the protocols of *dWorldEval* (``docs/protocols.md``): simulator ground truth
(``harness.envs``, ``harness.policies``, ``harness.data``), and later the adapter interface, suites and reports.
"""

__version__ = "0.1.0"
