"""har_utils: human action recognition at an assembly station from one RGB-D camera.

The sub-packages are the pipeline's stages, bottom to top (each imports only those before it):
core, sim, capture, perception, importers, evaluation, models, experiments, live; `cli` on top.
The calls a notebook needs are importable from here directly (``from har_utils import run_grid``);
they load their stage on first use, so ``import har_utils`` stays cheap.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# name -> module that defines it (a module name alone for sub-modules used as namespaces)
_FACADE = {
    "read_dataset": "core.dataset", "Dataset": "core.dataset", "load_task": "core.tasks",
    "write_synthetic_dataset": "sim.simulator",
    "open_source": "capture.sources", "record": "capture.record", "RecordingReader": "capture.recording",
    "open_pose_backend": "perception.pose_backends", "open_object_source": "perception.objects",
    "extract_recording": "perception.extract", "extract_recordings": "perception.extract",
    "qa_files": "perception.extract",
    "build_classifier": "models.train",
    "run_experiment": "experiments.experiment", "run_grid": "experiments.grid",
    "run_importance": "experiments.importance_run", "setup_tracking": "experiments.mlflow_io",
    "load_model": "live.streaming", "run_live": "live.runner",
    "figures": "evaluation.figures", "notebook_support": "experiments.notebook_support",
}
__all__ = sorted(_FACADE)


def __getattr__(name: str):
    module = _FACADE.get(name)
    if module is None:
        raise AttributeError(f"module 'har_utils' has no attribute {name!r}")
    mod = importlib.import_module(f".{module}", __name__)
    # a module used as a namespace (figures), unless it defines its namesake (capture.record.record)
    value = getattr(mod, name) if hasattr(mod, name) else mod
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_FACADE))
