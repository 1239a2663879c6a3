"""Briefly trained predictors for the live tests (one epoch on one recording: fast, and real nets)."""
from __future__ import annotations

from har_utils.core.features import group_slices
from har_utils.models.train import build_classifier


def train_predictor(ds, name: str, features: str, **hp):
    groups = ds.feature_groups(features)
    columns = [c for cols in groups.values() for c in cols]
    recs = [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes)) for r in ds.recording_ids]
    clf = build_classifier(name, len(ds.classes), group_slices(groups), {"epochs": 1, "threads": 1, **hp}, seed=0,
                           class_names=ds.classes, feature_names=columns)
    clf.fit(recs[:1], [], progress=False)
    return clf.predictor
