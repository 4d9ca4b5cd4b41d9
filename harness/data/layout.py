"""On-disk layout of a dataset: named constants, so code, tests and docs cannot drift.

    DIR/
      manifest.json               MANIFEST: config, versions, splits, shards with sha256 (written last)
      plan.json                   PLAN: the config and the episode plan, written first (resume key)
      shards/<task>_<k>_<split>.hdf5  one HDF5 file per shard: the episodes of one split among a task's k-th
                                  ``shard_size`` indices (LIBERO/robomimic layout, below), so a run that reads
                                  only the test split generates only its shards
      shards/<task>_<k>_<split>.json  SIDECAR: the shard's sha256 and episode summaries, written after it

HDF5 (robomimic/LIBERO layout; T actions per episode):
    data/                         attrs: env, format_version
    data/demo_<i>/                attrs: task, instruction, policy, noise, seed, success, num_samples (=T),
                                         first_success_step, split, episode_id
    data/demo_<i>/obs/<view>_image  uint8 (T+1, H, W, 3)   -- one more frame than actions: o_T is kept
    data/demo_<i>/obs/proprio       float64 (T+1, P)
    data/demo_<i>/actions           float32 (T, A)
    data/demo_<i>/states            float64 (T+1, S)       -- exact simulator integration state
    data/demo_<i>/progress          float32 (T+1,)
    data/demo_<i>/sim_success       bool (T+1,)
"""

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
PLAN = "plan.json"
SHARD_DIR = "shards"
DATA_GROUP = "data"
EPISODE_GROUP = "data/demo_{index}"
IMAGE_KEY = "obs/{view}_image"
PROPRIO_KEY = "obs/proprio"
ACTIONS_KEY = "actions"
STATES_KEY = "states"
PROGRESS_KEY = "progress"
SIM_SUCCESS_KEY = "sim_success"
SPLITS = ("train", "val", "test")


def shard_stem(task: str, k: int, split: str) -> str:
    return f"{task}_{k:03d}_{split}"


def shard_file(task: str, k: int, split: str) -> str:
    return f"{SHARD_DIR}/{shard_stem(task, k, split)}.hdf5"


def episode_id(task: str, index: int) -> str:
    return f"{task}/{index:04d}"
