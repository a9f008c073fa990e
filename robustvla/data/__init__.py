"""Demonstrations as LeRobotDatasets (lerobot's own format and loader)."""

import logging

# lerobot warns at length when torchcodec finds no FFmpeg; datasets here store images, not videos.
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)

from robustvla.data.demos import DatasetError, DemoConfig, data_dir, generate_demos, open_dataset, verify_dataset
from robustvla.data.features import libero_features

__all__ = ["DatasetError", "DemoConfig", "data_dir", "generate_demos", "libero_features", "open_dataset", "verify_dataset"]
