"""The simulated operators: each one's body size, handedness, speed and habits (checked against their
ranges), and the default cast a task is simulated with."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SimulatorError


@dataclass(frozen=True)
class Operator:
    """One simulated person: body size, tempo and working style."""

    id: str
    height_m: float = 1.75  # body scale: every limb length is a fixed fraction of it
    speed: float = 1.0  # > 1 works faster: durations are divided by it
    handedness: str = "right"  # the hand that receives, screws and presses
    shoulder_ratio: float = 0.235  # shoulder keypoint distance / height
    elbow_flare: float = 0.35  # 0..1: how far the elbows swing out while working
    lean_bias_deg: float = 3.0  # forward bend beyond what reaching needs
    screw_hz: float = 1.6  # hand circling frequency while screwing
    screw_amp_m: float = 0.025
    sway_m: float = 0.012  # standing sway of the body
    precision_m: float = 0.015  # spread of hand placement around a work location
    stance_m: float = 0.26  # ankle separation

    def __post_init__(self):
        limits = {
            "height_m": (1.2, 2.2),
            "speed": (0.3, 3.0),
            "shoulder_ratio": (0.15, 0.32),
            "elbow_flare": (0.0, 1.0),
            "lean_bias_deg": (-10.0, 30.0),
            "screw_hz": (0.2, 5.0),
            "screw_amp_m": (0.0, 0.1),
            "sway_m": (0.0, 0.1),
            "precision_m": (0.0, 0.1),
            "stance_m": (0.05, 0.6),
        }
        for name, (lo, hi) in limits.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise SimulatorError(f"Operator {self.id!r}: field {name!r} = {v!r} is outside [{lo}, {hi}]")
        if self.handedness not in ("right", "left"):
            raise SimulatorError(
                f"Operator {self.id!r}: field 'handedness' must be 'right' or 'left', got {self.handedness!r}"
            )


def default_operators(n: int, rng: np.random.Generator) -> list[Operator]:
    """``n`` distinct operators. Height and speed are stratified over their ranges (1.58-1.92 m,
    0.86-1.14) with each draw kept in the middle 40% of its stratum, so even two operators always
    differ clearly in size and tempo (two operators: heights at least 0.10 m apart). Shoulder
    breadth grows with height (broader relative shoulders in taller people); style is drawn freely."""
    if n < 1:
        raise SimulatorError(f"n_operators must be >= 1, got {n}")
    height_u = (np.arange(n) + 0.5 + 0.4 * (rng.random(n) - 0.5)) / n
    speed_u = (rng.permutation(n) + 0.5 + 0.4 * (rng.random(n) - 0.5)) / n
    ops = []
    for i in range(n):
        ops.append(
            Operator(
                id=f"op{i + 1}",
                height_m=round(1.58 + 0.34 * float(height_u[i]), 3),
                speed=round(0.86 + 0.28 * float(speed_u[i]), 3),
                handedness="right" if rng.random() < 0.88 else "left",
                shoulder_ratio=round(0.222 + 0.02 * float(height_u[i]) + float(rng.uniform(-0.003, 0.003)), 4),
                elbow_flare=round(0.15 + 0.5 * rng.random(), 3),
                lean_bias_deg=round(float(rng.uniform(0.0, 8.0)), 2),
                screw_hz=round(float(rng.uniform(1.1, 2.1)), 3),
                screw_amp_m=round(float(rng.uniform(0.015, 0.035)), 4),
                sway_m=round(float(rng.uniform(0.006, 0.02)), 4),
                precision_m=round(float(rng.uniform(0.008, 0.025)), 4),
                stance_m=round(float(rng.uniform(0.2, 0.32)), 3),
            )
        )
    return ops
