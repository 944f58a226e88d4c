"""The grasp dataset: one crash-safe format for sim collection, the robot daemon's real-grasp logs and fine-tuning.

Write::

    from policy.dataset import DatasetWriter, Observation, Attempt, Labels, LabelSource

    with DatasetWriter("runs/grasps") as w:
        with w.scene("seed7-s00042", seed=7):           # one atomic commit per scene (sim collection)
            oid = w.add_observation(Observation(frame=depth_frame, scene_id="seed7-s00042", objects=objs))
            aid = w.add_attempt(Attempt(observation_id=oid, T_world_wrist=T, command=cmd, status_before=s0,
                                        status_after=s1, tactile=frame, joint_positions_rad=q, labels=labels))
        w.relabel(aid, Labels(grasp_success=False, source=LabelSource.HUMAN, note="slipped after the lift"))

Read::

    from policy.dataset import DatasetReader

    with DatasetReader("runs/grasps") as r:
        r.info(); r.check()
        for a in r.attempts(task="pour", labelled_only=True): ...
        arrays = r.arrays()                              # columnar numpy arrays of every attempt
        for batch in r.iter_batches(64, seed=0): ...    # + the depth images, each decoded once per batch

See docs/dataset.md for the format and the reasons behind it.
"""

from policy.dataset.check import CheckReport, Problem, check_dataset
from policy.dataset.errors import (
    CorruptRecordError,
    DatasetError,
    DatasetLockedError,
    DatasetNotFoundError,
    DuplicateSceneError,
    InvalidRecordError,
    SchemaVersionError,
)
from policy.dataset.merge import MergeReport, completed_scene_ids, list_shards, merge_datasets, merge_into, merge_shards, shard_path
from policy.dataset.migrate import upgrade
from policy.dataset.reader import AttemptArrays, DatasetInfo, DatasetReader, SkippedRecord, TrainingBatch
from policy.dataset.records import (
    Attempt,
    AttemptRecord,
    LabelRecord,
    Labels,
    LabelSource,
    ObjectInfo,
    Observation,
    ObservationRecord,
    Prediction,
    SceneRecord,
    software_version,
)
from policy.dataset.schema import SCHEMA_VERSION
from policy.dataset.writer import DatasetWriter, WriterConfig

__all__ = [
    "SCHEMA_VERSION",
    "Attempt",
    "AttemptArrays",
    "AttemptRecord",
    "CheckReport",
    "CorruptRecordError",
    "DatasetError",
    "DatasetInfo",
    "DatasetLockedError",
    "DatasetNotFoundError",
    "DatasetReader",
    "DatasetWriter",
    "DuplicateSceneError",
    "InvalidRecordError",
    "LabelRecord",
    "LabelSource",
    "Labels",
    "MergeReport",
    "ObjectInfo",
    "Observation",
    "ObservationRecord",
    "Prediction",
    "Problem",
    "SceneRecord",
    "SchemaVersionError",
    "SkippedRecord",
    "TrainingBatch",
    "WriterConfig",
    "check_dataset",
    "completed_scene_ids",
    "list_shards",
    "merge_datasets",
    "merge_into",
    "merge_shards",
    "shard_path",
    "software_version",
    "upgrade",
]
