"""The MuJoCo / MJX pouring environment and its task for the active-learning experiments.

``envs.pouring_task`` (:func:`envs.task.pouring_task`) builds the experiment task; it is
imported on first use, so that ``import envs.datasets`` stays light.
"""

from __future__ import annotations

from typing import Any

__all__ = ["pouring_task"]


def __getattr__(name: str) -> Any:
    if name == "pouring_task":
        from envs.task import pouring_task

        return pouring_task
    raise AttributeError(f"module 'envs' has no attribute {name!r}")
