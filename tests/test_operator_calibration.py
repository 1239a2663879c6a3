"""Operator calibration (models.operator_calibration) and the step that reads it (preprocess operator_scale):
by hand, against an independent transcription of the rule on real movements, the CLI, and live = offline."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

from har_utils.cli import main
from har_utils.core.dataset import read_dataset
from har_utils.core.features import OPCAL, group_slices
from har_utils.importers.pose_csv import import_pose_csv
from har_utils.live.options import LiveError, LiveOptions
from har_utils.live.replay import FeatureReplaySource
from har_utils.live.runner import run_live
from har_utils.models.operator_calibration import (
    CalibrationError,
    calibrate_operators,
    live_reference,
    operator_references,
)
from har_utils.models.preprocess import Pipeline, PreprocessError
from har_utils.models.train import build_classifier

nan = np.nan
BODY = [f"pose2d.{j}.{a}" for j in ("neck", "r_shoulder", "r_wrist", "l_shoulder") for a in ("x", "y")]
HAND = [f"hands2d.r_{p}.{a}" for p in ("hand_wrist", "middle_mcp", "thumb_tip", "index_tip") for a in ("x", "y")]
GEO = ["r_thumb_tip-index_tip", "r_thumb_tip-hand_wrist", "r_index_tip-hand_wrist"]


def test_operator_scale_divides_the_geometry_and_its_trailing_maximum_by_hand():
    cols = BODY + HAND + [f"{OPCAL}.{n}" for n in GEO]
    p = Pipeline(["hand_geometry", "operator_scale", "trailing:10"], cols)
    assert not any(c.startswith(f"{OPCAL}.") for c in p.output_columns)  # consumed, never a net input
    hand = {"r_hand_wrist": (0, 0), "r_middle_mcp": (0, 2), "r_thumb_tip": (3, 0), "r_index_tip": (0, 4)}
    X = np.full((3, len(cols) + 1), nan)
    for t in range(3):
        for joint, (x, y) in hand.items():
            X[t, cols.index(f"hands2d.{joint}.x")] = x * (1 + t)  # the hand opens: every distance grows
            X[t, cols.index(f"hands2d.{joint}.y")] = y * (1 + t)
    X[:, len(cols)] = [0.0, 0.1, 0.2]
    # thumb-index: this person's usual 2.0; thumb-wrist: no reference (NaN); index-wrist: 0.5
    X[:, [cols.index(f"{OPCAL}.{n}") for n in GEO]] = [2.0, nan, 0.5]
    Y = p.apply(X)

    def out(name):
        return Y[:, p.output_columns.index(name)]

    # in palm lengths (palm 2 at t = 0, then the running median of 2, 4, 6): 5/2, then the same ratio
    np.testing.assert_allclose(out("handgeo.r_thumb_tip-index_tip"), [5 / 2 / 2, 10 / 3 / 2, 15 / 4 / 2])
    np.testing.assert_allclose(out("handgeo.r_thumb_tip-hand_wrist"), [3 / 2, 6 / 3, 9 / 4])  # as it was
    np.testing.assert_allclose(out("handgeo.r_index_tip-hand_wrist"), [4 / 2 / 0.5, 8 / 3 / 0.5, 12 / 4 / 0.5])
    np.testing.assert_allclose(out("trail.max.r_thumb_tip-index_tip"), np.maximum.accumulate([1.25, 5 / 3, 15 / 8]))
    s = p.stream()
    np.testing.assert_allclose(np.stack([s.step(x) for x in X]), Y, rtol=1e-6, equal_nan=True)


@pytest.mark.parametrize(
    "steps, columns, match",
    [
        (["operator_scale"], BODY + HAND + [f"{OPCAL}.{n}" for n in GEO], "add hand_geometry"),
        (["hand_geometry", "operator_scale"], BODY + HAND + [f"{OPCAL}.{GEO[0]}"], "2 of 3.*calibrate-operators"),
    ],
)
def test_operator_scale_without_what_it_divides_or_by_is_refused(steps, columns, match):
    with pytest.raises(PreprocessError, match=match):
        Pipeline(steps, columns)


# ----------------------------------------------------------------------------- real movements

MOVEMENTS = ("P1/P1_S_01", "P1/P1_L_01", "P1/P1_M_02", "P2/P2_M_02", "P2/P2_S_03")


@pytest.fixture(scope="module")
def imported(shared_data, tmp_path_factory):
    folder = shared_data / "reach_to_grasp"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    files = [folder / f"{m}.csv.gz" for m in MOVEMENTS]
    return import_pose_csv(files, tmp_path_factory.mktemp("oc") / "rtg", operator_regex=r"^(P\d+)_", time_faults="drop")


@pytest.fixture(scope="module")
def calibrated(imported, tmp_path_factory):
    return calibrate_operators(imported, tmp_path_factory.mktemp("oc") / "rtg_opcal")


def _p95_thumb_index(rec) -> float:
    """The rule transcribed independently: each joint carried forward, the palm (hand wrist to middle MCP)
    the median of the last 300 frames where it was seen, thumb-index over it, its 95th percentile."""
    t = rec.table

    def point(j):
        return t[[f"hands2d.r_{j}.x", f"hands2d.r_{j}.y"]].ffill().to_numpy()

    length = pd.Series(np.linalg.norm(point("middle_mcp") - point("hand_wrist"), axis=1))
    palm = length.rolling(300, min_periods=1).median().to_numpy()
    return float(np.nanpercentile(np.linalg.norm(point("index_tip") - point("thumb_tip"), axis=1) / palm, 95))


def test_each_recording_is_calibrated_from_the_same_persons_other_recordings(imported, calibrated):
    ids = imported.recording_ids
    p95 = {r: _p95_thumb_index(imported.recordings[r]) for r in ids}
    column = f"{OPCAL}.r_thumb_tip-index_tip"
    for r in ids:
        others = [o for o in ids if o != r and imported.operator_of(o) == imported.operator_of(r)]
        values = calibrated.recordings[r].table[column].to_numpy()
        assert (values == values[0]).all()  # one value for the whole recording
        np.testing.assert_allclose(values[0], np.median([p95[o] for o in others]), rtol=1e-5)
    ops = calibrated.manifest.extra["operator_calibration"]["operators"]
    np.testing.assert_allclose(ops["P1"][column], np.median([p95[r] for r in ids if r.startswith("P1")]), rtol=1e-5)
    assert sorted(ops) == ["P1", "P2"] and len(calibrated.manifest.groups[OPCAL]) == 30  # both hands' geometry
    # the rest of the dataset is the one calibrated
    for r in ids:
        pd.testing.assert_frame_equal(
            calibrated.recordings[r].table[imported.recordings[r].table.columns], imported.recordings[r].table
        )
    assert live_reference(calibrated.path, "P2")[column] == ops["P2"][column]


def test_what_cannot_be_calibrated_is_refused_naming_it(imported, calibrated, tmp_path):
    single = import_pose_csv(
        [_shared_file("P2/P2_M_02")], tmp_path / "single", operator_regex=r"^(P\d+)_", time_faults="drop"
    )
    with pytest.raises(CalibrationError, match=r"\['P2'\] have a single recording"):
        operator_references(single)
    with pytest.raises(CalibrationError, match="already has the group 'opcal'"):
        calibrate_operators(calibrated, tmp_path / "twice")
    with pytest.raises(CalibrationError, match=r"no calibration of operator 'P9' \(it has \['P1', 'P2'\]"):
        live_reference(calibrated.path, "P9")
    assert not (tmp_path / "twice").exists()


def _shared_file(movement: str):
    from shared_data import REACH_TO_GRASP

    return REACH_TO_GRASP / f"{movement}.csv.gz"


def test_cli_writes_the_calibrated_copy(imported, tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["calibrate-operators", str(imported.path), str(out)]) == 0
    assert "calibrated 2 operators: P1, P2" in capsys.readouterr().out
    assert OPCAL in read_dataset(out, require_labels=False).manifest.groups
    assert main(["calibrate-operators", str(imported.path), str(out)]) == 2  # never over what exists
    assert "exists" in capsys.readouterr().err


def test_live_with_the_operators_calibration_equals_offline(imported, calibrated):
    torch.set_num_threads(1)
    groups = calibrated.feature_groups("2d_hands_opcal")
    raw = [c for cols in groups.values() for c in cols]
    steps = ["center:neck", "scale:shoulders", "carry_forward", "hand_geometry", "operator_scale", "trailing"]
    hp = {"epochs": 1, "threads": 1, "preprocess": [*steps, "drop:pose2d+hands2d+root"]}
    clf = build_classifier("fnn", 2, group_slices(groups), hp, 0, ["rest", "reach"], raw)
    cols = clf.input_columns
    rid = calibrated.recording_ids[0]
    train = [(calibrated.recordings[rid].matrix(cols), np.arange(len(calibrated.recordings[rid])) % 2)]
    clf.fit(train, [], progress=False)
    # the camera's stream (the UNcalibrated recording) with P1's calibration over all their recordings
    calibration = live_reference(calibrated.path, "P1")
    X_cal = calibrated.recordings[rid].table.assign(**calibration).pipe(lambda t: t[cols].to_numpy(np.float64))
    offline = clf.predict_proba(X_cal)[:120]
    seen = []
    source = FeatureReplaySource(imported, rid, realtime=False, stop=120)
    run_live(source, clf.predictor, LiveOptions(calibration=calibration), publish=False, on_message=seen.append)
    proba = np.array([[m["probabilities"][c] for c in ("rest", "reach")] for m in seen if m.get("type") != "gap"])
    np.testing.assert_allclose(proba, offline, atol=1e-5, rtol=0)
    assert len(proba) == 120 and OPCAL not in imported.manifest.groups
    with pytest.raises(LiveError, match="an operator's calibration: give --calibration DATASET --operator NAME"):
        run_live(FeatureReplaySource(imported, rid, realtime=False, stop=5), clf.predictor, publish=False)


def test_har_live_takes_the_calibration_by_operator(imported, calibrated, tmp_path, capsys):
    from har_utils.models.model_file import save_model

    torch.set_num_threads(1)
    groups = calibrated.feature_groups("2d_hands_opcal")
    raw = [c for cols in groups.values() for c in cols]
    steps = ["center:neck", "scale:shoulders", "carry_forward", "hand_geometry", "operator_scale", "trailing"]
    clf = build_classifier(
        "fnn", 2, group_slices(groups), {"epochs": 1, "threads": 1, "preprocess": steps}, 0, ["rest", "reach"], raw
    )
    rid = calibrated.recording_ids[0]
    clf.fit([(calibrated.recordings[rid].matrix(clf.input_columns)[:100], np.arange(100) % 2)], [], progress=False)
    folder = save_model(tmp_path / "model", clf)
    live = ["live", "--model", str(folder), "--source", f"replay:{imported.path}", "--recording", rid]
    live += ["--no-publish", "--as-fast-as-possible", "--max-frames", "20", "--summary", str(tmp_path / "s.json")]
    # the model also reads the frame's time stamp (trailing), which a replayed dataset has as its time column,
    # not as a feature column: the replay check accepts it (it used to refuse every such model)
    assert main([*live, "--calibration", str(calibrated.path), "--operator", "P1"]) == 0
    assert json.loads((tmp_path / "s.json").read_text())["frames"] == 20
    capsys.readouterr()
    assert main(live) == 2
    assert "give --calibration DATASET --operator NAME" in capsys.readouterr().err
    assert main([*live, "--calibration", str(calibrated.path)]) == 2
    assert "go together" in capsys.readouterr().err
    assert main([*live, "--calibration", str(calibrated.path), "--operator", "P7"]) == 2
    assert "no calibration of operator 'P7'" in capsys.readouterr().err
