"""The quick profile with its ``[judge]`` table changed from the command line, for the judge benchmarks.

``--judge KEY=VALUE`` (repeatable) sets one ``JudgeConfig`` key; VALUE is read as a TOML value (``3``,
``"goal-distance"``; a bare word is taken as a string), so ``--judge target=goal-distance --judge
policy_episodes=3`` is the predicate judge trained on the policies' rollouts too. The judge is trained on first
use into its own checkpoint folder (``harness.judges.classifier.judge_model_key``).
"""

from __future__ import annotations

import dataclasses
import tomllib

from harness.config import JudgeConfig, Profile, config_from_table, load_profile
from harness.errors import ConfigError


def parse_override(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"--judge {text!r}: expected KEY=VALUE, e.g. target=goal-distance")
    try:
        return key.strip(), tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key.strip(), value  # a bare word: a string


def quick_with_judge(overrides: list[str]) -> Profile:
    """The quick profile with ``overrides`` applied to its judge (unknown keys and bad values refused by name)."""
    prof = load_profile("quick")
    table = {**prof.judge.to_json(), **dict(parse_override(o) for o in overrides)}
    return dataclasses.replace(prof, judge=config_from_table(JudgeConfig, table, "--judge"))
