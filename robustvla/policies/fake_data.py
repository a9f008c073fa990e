"""A small synthetic LIBERO-schema LeRobotDataset for tests and benchmarks (no simulator).

Each episode has a target square drawn in the agent-view image at a random place; the robot
state moves toward it and the actions are smooth (the velocity toward the target, plus a gripper
that closes near it). A policy must read the image to act well, so the data also serves as a
quick learnability probe for a vision tower.

Example:
    >>> import tempfile
    >>> ds = make_fake_dataset(tempfile.mkdtemp() + "/fake", episodes=2, length=12, resolution=32)
    >>> ds.num_episodes, ds.num_frames, sorted(ds.meta.stats)[:2]
    (2, 24, ['action', 'episode_index'])
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DEFAULT_TASKS = ("pick up the black bowl and place it on the plate", "put the cream cheese in the bowl")


def fake_episode(rng: np.random.Generator, length: int, resolution: int):
    """Images (T,H,W,3) x2, states (T,8), actions (T,7) of one synthetic episode."""
    r = resolution
    target = rng.uniform(0.2, 0.8, size=2)
    pos = rng.uniform(0.2, 0.8, size=2)
    base = rng.integers(0, 60, size=(r, r, 3), dtype=np.uint8)
    colour = np.array([230, 40, 40], dtype=np.uint8)
    img1, img2, states, actions = [], [], [], []
    s = max(2, r // 10)
    for t in range(length):
        vel = np.clip(2.0 * (target - pos), -1, 1)
        grip = 1.0 if np.linalg.norm(target - pos) < 0.1 else -1.0
        a = np.zeros(7, np.float32)
        a[:2], a[2], a[6] = vel, np.sin(t / 5.0) * 0.2, grip
        state = np.zeros(8, np.float32)
        state[:2], state[2], state[6:] = pos, 0.1 * t / length, (0.04 if grip < 0 else 0.0)
        im = base.copy()
        ty, tx = (target * (r - s)).astype(int)
        im[ty : ty + s, tx : tx + s] = colour
        py, px = (pos * (r - s)).astype(int)
        im[py : py + s, px : px + s] = (40, 200, 40)
        wrist = np.roll(base, shift=int(pos[0] * r), axis=1)
        img1.append(im), img2.append(wrist), states.append(state), actions.append(a)
        pos = np.clip(pos + 0.05 * vel + rng.normal(0, 0.005, 2), 0, 1)
    return np.stack(img1), np.stack(img2), np.stack(states), np.stack(actions)


def make_fake_dataset(root: str | Path, episodes: int = 4, length: int = 30, resolution: int = 64, tasks=DEFAULT_TASKS, seed: int = 0, drop_features: tuple[str, ...] = ()):
    """Write (or reopen) a synthetic LeRobotDataset at ``root``; returns the ``LeRobotDataset``.

    ``drop_features`` leaves features out of the schema (to test schema errors)."""
    import logging

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    import datasets

    datasets.disable_progress_bars()  # one "Map" bar per saved episode otherwise
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from robustvla.data.features import libero_features

    root = Path(root)
    if (root / "meta" / "info.json").exists():
        return LeRobotDataset("robustvla/fake", root=root)
    features = {k: v for k, v in libero_features(resolution).items() if k not in drop_features}
    ds = LeRobotDataset.create("robustvla/fake", fps=20, root=root, features=features, use_videos=False)
    rng = np.random.default_rng(seed)
    for ep in range(episodes):
        im1, im2, st, ac = fake_episode(rng, length, resolution)
        for t in range(length):
            frame = {"task": tasks[ep % len(tasks)]}
            for key, val in (("observation.images.image", im1[t]), ("observation.images.image2", im2[t]), ("observation.state", st[t]), ("action", ac[t])):
                if key in features:
                    frame[key] = val
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset("robustvla/fake", root=root)
