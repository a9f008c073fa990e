"""Versions of the packages a result depends on (logged with every run)."""

from __future__ import annotations

from importlib import metadata

TRACKED_PACKAGES = ("lerobot", "torch", "mujoco", "robosuite", "hf-libero")


def package_versions(packages: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str]:
    out = {}
    for name in packages:
        try:
            out[f"version.{name}"] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[f"version.{name}"] = "absent"
    return out
