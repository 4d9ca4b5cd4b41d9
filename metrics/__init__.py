"""Metric modules (LPIPS, ΔLPIPS, round-trip, action shuffle, Pearson r, MMRV): pure functions + thin classes.

Definitions are fixed by ``../shared/DESIGN.md``; they arrive with the suites (issue 3).
"""
