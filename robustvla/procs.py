"""Worker processes that leave with their parent.

A pool worker whose parent is killed (SIGKILL, the OOM killer, papermill's kernel stopped) would
otherwise live on, idle, holding its envs and policies (5-9 GB each at cpu for an eval worker)
until the machine runs out of memory. Evaluation pools (:mod:`robustvla.eval.harness`) and demo
generation (:mod:`robustvla.data.demos`) start their workers with :func:`exit_with_parent`.
"""

from __future__ import annotations

import os
import threading
import time

PARENT_POLL_S = 2.0  # how often a worker checks that its parent is alive


def exit_with_parent(parent: int) -> None:
    """Leave this process as soon as its parent ``parent`` is gone (a pool initializer)."""

    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


__all__ = ["PARENT_POLL_S", "exit_with_parent"]
