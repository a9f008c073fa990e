"""Versions of the packages a result depends on (logged with every run)."""

from __future__ import annotations

import functools
import os
import platform
from importlib import metadata
from pathlib import Path

TRACKED_PACKAGES = ("lerobot", "torch", "mujoco", "robosuite", "hf-libero")


def package_versions(packages: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str]:
    """``{"version.<package>": version}`` ("absent" when not installed), read once per process
    (every evaluated cell logs them: 18 ms a read)."""
    return dict(_installed_versions(tuple(packages)))


@functools.lru_cache(maxsize=None)
def _installed_versions(packages: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    out = []
    for name in packages:
        try:
            out.append((f"version.{name}", metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((f"version.{name}", "absent"))
    return tuple(out)


def machine_description() -> str:
    """The machine a result was measured on, in words: CPU model, cores, GPU (reports say it)."""
    cpu = platform.processor() or platform.machine()
    info = Path("/proc/cpuinfo")
    if info.exists():
        names = [line.split(":", 1)[1].strip() for line in info.read_text().splitlines() if line.startswith("model name")]
        cpu = names[0] if names else cpu
    try:
        import torch  # heavy and optional: torch

        gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    except ImportError:
        gpu = "no GPU"
    return f"{cpu}, {os.cpu_count()} cores, {gpu}"
