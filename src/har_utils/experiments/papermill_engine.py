"""`papermill --engine har ...`: papermill's own nbclient engine with the kernel settings every notebook
run of the project uses (progress.papermill_kwargs: CurveZMQ keys provisioned by the kernel manager).

The papermill command has no option for the kernel manager's settings; an engine is papermill's
documented way to change how a notebook is executed, found through the `papermill.engine` entry point
in pyproject.toml. papermill loads every such entry point when it is imported, so this module imports
nothing heavy.
"""

from __future__ import annotations

from typing import Any

# When this module is the first to import papermill, papermill loads its entry points (this module, half
# imported) before the class below exists: the name is there, and the class is registered again below.
HarEngine: Any = None

from papermill.engines import NBClientEngine, papermill_engines  # noqa: E402

from .progress import papermill_kwargs  # noqa: E402


class HarEngine(NBClientEngine):  # type: ignore[no-redef]  # noqa: F811
    """NBClientEngine whose kernels start with the project's kernel-manager settings."""

    @classmethod
    def execute_managed_notebook(cls, nb_man: Any, kernel_name: str, **kwargs: Any) -> Any:
        return super().execute_managed_notebook(nb_man, kernel_name, **{**papermill_kwargs(), **kwargs})


papermill_engines.register("har", HarEngine)
