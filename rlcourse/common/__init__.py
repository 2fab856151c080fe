"""Shared parts of the deep RL algorithms: config, seeding, replay, run directory, runner.

``soft_update`` and ``mlp`` (:mod:`rlcourse.common.networks`) are re-exported
lazily: importing torch takes seconds, and ``rlcourse --help`` or the run-directory readers
do not need it.
"""

__all__ = ["mlp", "soft_update"]


def __getattr__(name: str):
    if name in __all__:
        from rlcourse.common import networks

        return getattr(networks, name)
    raise AttributeError(f"module 'rlcourse.common' has no attribute {name!r}")
