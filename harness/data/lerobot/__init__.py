"""LeRobot datasets in and out: ``import_lerobot`` makes a harness dataset of a local LeRobotDataset directory
(``reading``), ``export_lerobot`` writes any harness dataset as a LeRobot v3.0 dataset (``writing``); ``spec`` holds
the format both follow. Neither needs the ``lerobot`` package: parquet is read and written with pyarrow/pandas,
camera videos are decoded and encoded with PyAV (FFmpeg). docs/real_data.md is the user's guide.
"""

from harness.data.lerobot.reading import import_lerobot
from harness.data.lerobot.writing import export_lerobot

__all__ = ["export_lerobot", "import_lerobot"]
