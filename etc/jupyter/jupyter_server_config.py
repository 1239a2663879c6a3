# JupyterLab settings for this project's .venv (make copies this file to .venv/etc/jupyter/, a
# config folder only that venv's `jupyter` reads, so a user's other Jupyter installs are untouched).
import os

c = get_config()  # noqa: F821 (provided by Jupyter when it loads this file)

# Local only: the notebooks run code; nothing on the network should reach them.
c.ServerApp.ip = "127.0.0.1"
# Containers run as root, where `jupyter lab` refuses to start without --allow-root; allow it
# only then, so a normal user's setup stays as Jupyter ships it.
if hasattr(os, "geteuid") and os.geteuid() == 0:
    c.ServerApp.allow_root = True
# Kernels get CurveZMQ keys (no "Kernel is running over TCP without encryption" warning per
# kernel), as har_utils' papermill runs do (experiments/progress.py).
c.KernelManager.transport_encryption = "auto"
