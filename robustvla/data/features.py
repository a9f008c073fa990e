"""The LeRobot schema of LIBERO demonstrations (the same names and shapes as lerobot's
LIBERO datasets, e.g. ``HuggingFaceVLA/libero``): both cameras upright, 8-d state, 7-d action,
the instruction as the frame's ``task``. ``fps`` is LIBERO's control rate (20 Hz)."""

from __future__ import annotations

LIBERO_FPS = 20
IMAGE_KEYS = ("observation.images.image", "observation.images.image2")  # agent view, wrist
STATE_KEY = "observation.state"
ACTION_KEY = "action"
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z", "gripper_left", "gripper_right"]
ACTION_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]


def libero_features(resolution: int) -> dict:
    """Feature spec for ``LeRobotDataset.create`` at ``resolution`` x ``resolution`` pixels.

    Images are stored as images (PNG in parquet), not videos: a CPU training run decodes them
    once and holds the frames in RAM."""
    image = {"dtype": "image", "shape": (resolution, resolution, 3), "names": ["height", "width", "channel"]}
    return {
        IMAGE_KEYS[0]: dict(image),
        IMAGE_KEYS[1]: dict(image),
        STATE_KEY: {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        ACTION_KEY: {"dtype": "float32", "shape": (7,), "names": ACTION_NAMES},
    }


def check_schema(features: dict, required=(IMAGE_KEYS[0], STATE_KEY, ACTION_KEY)) -> None:
    """Raise ``ValueError`` naming what a dataset lacks for a LIBERO policy."""
    missing = [k for k in required if k not in features]
    if missing:
        raise ValueError(f"dataset lacks features {missing}; it has {sorted(features)}")
    if tuple(features[ACTION_KEY]["shape"]) != (7,):
        raise ValueError(f"action must be 7-d, the dataset's is {features[ACTION_KEY]['shape']}")
    if tuple(features[STATE_KEY]["shape"]) != (8,):
        raise ValueError(f"observation.state must be 8-d, the dataset's is {features[STATE_KEY]['shape']}")
