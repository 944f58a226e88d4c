"""Grasp collection in simulation at scale: the paper's per-scene procedure through the runtime's attempt executor, run by
local worker processes or Ray tasks, written crash-safely into one dataset (:mod:`policy.dataset`).

    from runtime.collect import CollectConfig, PoolConfig
    from runtime.collect.driver import run_collection

    report = run_collection("runs/grasps", CollectConfig(scenes=2500, grasps_per_scene=4), pool=PoolConfig(workers=2))

Modules: :mod:`~runtime.collect.scene` (one scene: the procedure), :mod:`~runtime.collect.driver` (queue, retries, resume,
Ctrl-C), :mod:`~runtime.collect.pool` (local workers), :mod:`~runtime.collect.ray_backend` (Ray tasks),
:mod:`~runtime.collect.progress` (rate, ETA, the bar). ``vtgrasp collect`` is the command; docs/collect.md has the commands
for 10,000 grasps locally and on a Ray cluster. This package imports neither SAPIEN nor Ray; the driver does when it runs.
"""

from runtime.collect.config import CollectConfig, PoolConfig, RayConfig
from runtime.collect.errors import CollectError, ResumeError, WorkerStartError

__all__ = ["CollectConfig", "CollectError", "PoolConfig", "RayConfig", "ResumeError", "WorkerStartError"]
