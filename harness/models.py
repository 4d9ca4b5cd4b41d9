"""The one registry of world models (adapters).

Built-ins are lazy ``"module:attr"`` targets (registry key = folder = ``Adapter.name``); third-party adapters
register through the entry-point group ``harness.adapters`` (README, "Add your own world model").
"""

from __future__ import annotations

from harness.registry import Registry
from harness.world_model import WorldModel

ENTRY_POINT_GROUP = "harness.adapters"

ADAPTERS: Registry[WorldModel] = Registry(
    "world model", base_cls=WorldModel, entry_point_group=ENTRY_POINT_GROUP,
    builtins={
        # docs/protocols.md: every table carries both reference rows, the floor and the no-dynamics baseline.
        "oracle": "adapters.oracle:OracleAdapter",
        "copy-last": "adapters.copy_last:CopyLastAdapter",
        # the paper's model (Sec. 3), trained from scratch by the harness
        "dworldeval": "adapters.dworldeval.adapter:DWorldEvalAdapter",
        # the video-diffusion baselines of Sec. 4.1, on one latent backbone (adapters/latent_diffusion)
        "worldeval": "adapters.worldeval.adapter:WorldEvalAdapter",
        "worldgym": "adapters.worldgym.adapter:WorldGymAdapter",
        "ctrlworld": "adapters.ctrlworld.adapter:CtrlWorldAdapter",
    },
)
