"""Shared parts of the live tests: briefly trained predictors (one epoch on one recording: fast, and
real nets) and the synthetic scene's true joints as a pose source."""

from __future__ import annotations

import numpy as np

from har_utils.core.features import group_slices
from har_utils.models.train import build_classifier


def train_predictor(ds, name: str, features: str, **hp):
    groups = ds.feature_groups(features)
    columns = [c for cols in groups.values() for c in cols]
    recs = [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes)) for r in ds.recording_ids]
    clf = build_classifier(
        name,
        len(ds.classes),
        group_slices(groups),
        {"epochs": 1, "threads": 1, **hp},
        seed=0,
        class_names=ds.classes,
        feature_names=columns,
    )
    clf.fit(recs[:1], [], progress=False)
    return clf.predictor


class TruthPoses:
    """Poses by frame index (a FramePoses, as OpenPose JSON output is): the synthetic scene's true
    joints; nobody in the frames of `hide`."""

    name = "synthetic-truth"

    def __init__(self, source, hide: range = range(0)):
        self.source, self.hide = source, hide

    def poses_at(self, frame: int) -> np.ndarray:
        if frame in self.hide:
            return np.zeros((0, 18, 3))
        xy = self.source.truth(frame)["joints_px"]
        return np.concatenate([xy, np.ones((18, 1))], axis=1)[None]
