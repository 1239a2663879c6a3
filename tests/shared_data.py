"""Where the real recorded data lives: ../shared/data beside the checkout (HAR_SHARED_DATA moves it).

Tests import SHARED_DATA from here (or use the `shared_data` fixture) so CI's layout — a fresh
clone with a copy of shared/ beside it — and a developer's checkout find the same files.
"""

import os
from pathlib import Path

SHARED_DATA = Path(os.environ.get("HAR_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
COCO18_CSV = SHARED_DATA / "coco18_csv" / "stand_walk_squat_wave.csv"
REACH_TO_GRASP = SHARED_DATA / "reach_to_grasp"
