"""CONTRIBUTING.md's recipes, proven: a throwaway pose backend added with one register() line is a
choice of `har extract`, its help lists it, and extraction runs with it. (The model recipe is proven
in tests/test_registry.py.)"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from har_utils.cli import build_parser, main
from har_utils.core.dataset import read_dataset
from har_utils.core.features import pose2d_columns
from har_utils.perception.pose_backends import POSE_BACKENDS

ROOT = Path(__file__).resolve().parents[1]


class CentrePose:
    """One person standing in the middle of every image: 18 joints on a vertical line."""

    name = "centre"

    def __init__(self, spread: float = 0.5):
        self.spread = spread

    def estimate(self, image_bgr: np.ndarray) -> np.ndarray:
        h, w = image_bgr.shape[:2]
        ys = np.linspace(0.5 - self.spread / 2, 0.5 + self.spread / 2, 18) * h
        return np.stack([np.full(18, w / 2), ys, np.ones(18)], axis=1)[None]


@pytest.fixture
def centre_backend():
    from har_utils.core.scheme_strings import FLOAT, Option

    POSE_BACKENDS.register(
        "centre",
        lambda s, **kw: CentrePose(**{**s.options, **kw}),
        "a person in the image centre (a test's throwaway backend)",
        options={"spread": Option(FLOAT, "height of the person as a fraction", default=0.5)},
    )
    yield
    POSE_BACKENDS._entries.pop("centre")


def test_a_pose_backend_added_by_one_register_line_is_a_choice_of_har_extract(centre_backend, tmp_path, capsys):
    rec = tmp_path / "rec"
    assert main(["record", "synthetic:ech?size=160x120&scale=0.05&fps=13", str(rec), "--frames", "8"]) == 0
    help_text = build_parser()._subparsers._group_actions[0].choices["extract"].format_help()
    assert "centre" in help_text
    out = tmp_path / "ds"
    assert main(["extract", str(rec), "--out", str(out), "--pose", "centre?spread=0.25", "--objects", "none"]) == 0
    ds = read_dataset(out, require_labels=False)
    table = ds.recordings[ds.recording_ids[0]].table
    xy = table[pose2d_columns()].to_numpy().reshape(len(table), 18, 2)
    assert np.allclose(xy[..., 0], 80) and np.allclose(xy[:, -1, 1] - xy[:, 0, 1], 0.25 * 120)
    capsys.readouterr()
    assert main(["extract", str(rec), "--out", str(tmp_path / "x"), "--pose", "centre?size=3"]) == 2
    assert "unknown option 'size'" in capsys.readouterr().err


def test_every_recipe_names_at_most_three_files_and_a_test_that_exists():
    text = (ROOT / "CONTRIBUTING.md").read_text()
    recipes = re.findall(r"^## (How to add .*?)\n(.*?)(?=^## |\Z)", text, flags=re.S | re.M)
    assert {t.split(" add ")[1].split()[1] for t, _ in recipes} >= {"model", "pose", "importer", "metric"}
    for title, body in recipes:
        files = re.findall(r"^\d\. `([^`]+)`", body, flags=re.M)
        assert 1 <= len(files) <= 3, f"{title}: {files}"
        tests = re.findall(r"Test to copy: `(tests/[^`]+)`", body)
        assert tests and all((ROOT / t.split("::")[0]).is_file() for t in tests), f"{title}: {tests}"
