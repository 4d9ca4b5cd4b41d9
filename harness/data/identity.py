"""A dataset's two identities: the *recipe* (what was asked for) and the *content* (what this machine generated).

- ``recipe_hash``: the data config (less the worker count), the plan version and the data-format version. It is
  the same on every machine, so checkpoints (the cache's and the ones the repository ships) are keyed by it.
- the *content*: per episode, a digest of each array group the harness records (``ARRAY_GROUPS``), taken from the
  arrays themselves, so neither HDF5's or zlib's bytes nor the grouping of episodes into shard files enter it.
  ``content_hash`` digests them all. Two machines that generate the same recipe should produce the same content
  (``docs/design.md#machine-independence`` says how far that holds); where they do not, ``compare_content``
  says which groups differ in how many episodes, with what the metrics read (frames, actions, success,
  progress) apart from what they do not (proprio, states).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

#: the array groups of an episode, each digested on its own: the first frame (o_0 of every view, rendered right
#: after the reset) apart from the frames after it, so a difference at the reset is told from one in the dynamics
ARRAY_GROUPS = ("first_frame", "frames", "actions", "success", "progress", "proprio", "states")
#: what the world models, the suites and the metrics read of a dataset; proprio and states are recorded for
#: policies and the simulator's exact replay but read by no metric
READ_BY_METRICS = ("first_frame", "frames", "actions", "success", "progress")
DIGEST_CHARS = 16


def recipe_hash(config: dict, plan_version: int, format_version: int, exclude=("workers",)) -> str:
    """The machine-independent identity of a dataset: its config (JSON, less ``exclude``) and versions."""
    doc = {k: v for k, v in config.items() if k not in exclude}
    doc["plan_version"], doc["format_version"] = int(plan_version), int(format_version)
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:DIGEST_CHARS]


def episode_digests(episode) -> dict[str, str]:
    """One digest per array group of one episode: anything with ``frames`` ({view: array}, digested in view-name
    order), ``actions``, ``sim_success``, ``progress``, ``proprio`` and ``states`` (an episode as recorded,
    ``harness.data.episode.EpisodeRecord``, or as read back, ``harness.data.reader.Episode``)."""
    views = sorted(episode.frames)
    names = np.frombuffer(",".join(views).encode(), np.uint8)
    return {
        "first_frame": _digest(names, *(episode.frames[v][:1] for v in views)),
        "frames": _digest(names, *(episode.frames[v][1:] for v in views)),
        "actions": _digest(episode.actions),
        "success": _digest(np.asarray(episode.sim_success, dtype=bool)),
        "progress": _digest(episode.progress),
        "proprio": _digest(episode.proprio),
        "states": _digest(episode.states),
    }


def content_hash(digests: dict[str, dict[str, str]]) -> str:
    """The content identity of a set of episodes: their per-group digests, in episode-id order."""
    h = hashlib.sha256()
    for eid in sorted(digests):
        h.update(eid.encode())
        for group in ARRAY_GROUPS:
            h.update(digests[eid][group].encode())
    return h.hexdigest()[:16]


def compare_content(ours: dict[str, dict[str, str]], reference: dict[str, dict[str, str]]) -> dict:
    """How the episodes ``ours`` differ from ``reference`` (both: episode id -> group digests), over the
    episodes both hold: per group, how many were compared and which differ; and the ids only one side has."""
    common = sorted(set(ours) & set(reference))
    groups = {}
    for group in ARRAY_GROUPS:
        differ = [e for e in common if ours[e].get(group) != reference[e].get(group)]
        groups[group] = {"compared": len(common), "differ": len(differ), "examples": differ[:3]}
    return {"episodes_compared": len(common), "groups": groups,
            "only_here": sorted(set(ours) - set(reference)), "only_in_reference": sorted(set(reference) - set(ours)),
            "identical": all(g["differ"] == 0 for g in groups.values()),
            "identical_for_metrics": all(groups[g]["differ"] == 0 for g in READ_BY_METRICS)}


def describe_comparison(comparison: dict, reference_name: str = "the reference") -> str:
    """One sentence: identical, or which groups differ in how many of the compared episodes."""
    n = comparison["episodes_compared"]
    groups = comparison["groups"]
    same = [g for g in ARRAY_GROUPS if groups[g]["differ"] == 0]
    differ = [f"{g} in {groups[g]['differ']}/{n} episodes" for g in ARRAY_GROUPS if groups[g]["differ"]]
    if not differ:
        text = f"identical to {reference_name} in every array of all {n} episodes compared"
    else:
        verdict = ("what the metrics read (frames, actions, success, progress) is identical"
                   if comparison["identical_for_metrics"] else "WHAT THE METRICS READ DIFFERS")
        text = (f"differs from {reference_name}: {'; '.join(differ)} ({verdict}; identical: "
                f"{', '.join(same) or 'none'})")
    missing = len(comparison["only_in_reference"])
    return text + (f"; {missing} of its episodes are not in this dataset" if missing else "")
