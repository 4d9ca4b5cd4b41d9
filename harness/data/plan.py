"""The episode plan: which policy runs which seed of which task, in which split and shard.

Everything is a deterministic function of the data config, so the same config gives the same dataset and a
resumed generation knows exactly what is missing.

Seeds: episode ``i`` of every task uses seed ``config.seed + i``.
Policies: per task, ``round(N * failure_share)`` episodes, spread evenly over the indices, come from the
suboptimal policies; the rest from the expert. The suboptimal episodes of all tasks are dealt
``failure_policies`` in one rotation that carries on from task to task (plan version 2), so every listed policy
appears as soon as the dataset has as many suboptimal episodes as there are policies, and each appears equally
often (within one) -- also on platforms with few episodes a task, where restarting the rotation at every task
(version 1) never reached the last policies of the list.
Splits (fixed by seed): within each task and each policy group (expert / suboptimal) the members, in seed
order, are dealt test first, then val, then train, with ``max(1, round(n * fraction))`` test episodes when the
fraction is > 0 (``test_fraction`` for the expert group, ``failure_test_fraction`` for the suboptimal one) --
so the test split always holds expert episodes (D_succ, Table 1 "Expert") and suboptimal ones (D_fail,
"Failure"). Whether each test episode *is* a success is the simulator's verdict, recorded after generation;
``D_succ``/``D_fail`` in the manifest use that verdict. The suboptimal group gets the larger test share because
only some of its episodes fail.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from harness.config import DataConfig
from harness.data import layout

# Bumped whenever the same config would give another plan; part of DataConfig.recipe_hash, so a dataset of an
# older plan is never taken from the cache for a newer one. 2: one policy rotation across tasks, and
# failure_test_fraction.
PLAN_VERSION = 2


@dataclass(frozen=True)
class EpisodePlan:
    task: str
    index: int
    seed: int
    policy: str
    split: str
    shard: str  # shard file, relative to the dataset dir

    @property
    def episode_id(self) -> str:
        return layout.episode_id(self.task, self.index)

    def to_json(self) -> dict:
        return asdict(self)


def _deal_splits(members: list[int], cfg: DataConfig, test_fraction: float) -> dict[int, str]:
    n = len(members)
    n_test = max(1, round(n * test_fraction)) if test_fraction > 0 and n > 0 else 0
    n_val = round(n * cfg.val_fraction) if cfg.val_fraction > 0 else 0
    if n_test + n_val >= n and n > 1:  # keep at least one training episode per group when possible
        n_val = max(0, n - 1 - n_test)
    out = {}
    for k, i in enumerate(members):
        out[i] = "test" if k < n_test else "val" if k < n_test + n_val else "train"
    return out


def plan_episodes(cfg: DataConfig) -> list[EpisodePlan]:
    plans = []
    n = cfg.episodes_per_task
    dealt = 0  # suboptimal episodes dealt so far, over all tasks: the policy rotation's position
    for task in cfg.tasks:
        failure = [i for i in range(n) if int((i + 1) * cfg.failure_share) > int(i * cfg.failure_share)]
        expert = [i for i in range(n) if i not in set(failure)]
        split = {**_deal_splits(expert, cfg, cfg.test_fraction),
                 **_deal_splits(failure, cfg, cfg.failure_test_fraction)}
        policy = {i: "expert" for i in expert}
        policy.update({i: cfg.failure_policies[(dealt + k) % len(cfg.failure_policies)]
                       for k, i in enumerate(failure)})
        dealt += len(failure)
        for i in range(n):
            plans.append(EpisodePlan(task=task, index=i, seed=cfg.seed + i, policy=policy[i], split=split[i],
                                     shard=layout.shard_file(task, i // cfg.shard_size, split[i])))
    return plans


def group_by_shard(plans: list[EpisodePlan]) -> dict[str, list[EpisodePlan]]:
    shards: dict[str, list[EpisodePlan]] = {}
    for p in plans:
        shards.setdefault(p.shard, []).append(p)
    return shards
