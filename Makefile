# The two README commands: `make demo` (train + evaluate, logged to MLflow) and `make test`.
# Both create or reuse .venv from environment.lock; nothing else needs installing by hand.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
MP_STAMP := $(VENV)/.installed-mediapipe

.PHONY: demo test test-all bench lock ui lab clean-venv mediapipe

$(STAMP): environment.lock pyproject.toml etc/jupyter/jupyter_server_config.py
	@test -x $(PY) || { echo "==> creating $(VENV) with $(PYTHON)"; $(PYTHON) -m venv $(VENV); }
	@echo "==> installing the $$(grep -c '==' environment.lock) pinned packages of environment.lock into $(VENV)"
	@echo "    (torch, MLflow, JupyterLab, papermill, OpenCV, ...; about 2.5 min the first time, silent meanwhile)"
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment.lock
	@echo "==> installing har_utils itself (editable: src/ is used as you edit it)"
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@# JupyterLab config read only by this venv's jupyter: 127.0.0.1, --allow-root when root (containers)
	@mkdir -p $(VENV)/etc/jupyter && cp etc/jupyter/jupyter_server_config.py $(VENV)/etc/jupyter/
	@touch $(STAMP)
	@echo "==> $(VENV) ready"

# The optional MediaPipe extra (pose from photos/video offline). It shares cv2/ with
# opencv-python-headless, so after installing we check that OpenCV is still 4.14 with the
# Caffe and Darknet importers the OpenPose and YOLOv4 backends need.
$(MP_STAMP): $(STAMP) environment-mediapipe.lock
	@echo "==> installing the optional MediaPipe extra (environment-mediapipe.lock; about 30 s)"
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment-mediapipe.lock
	$(PY) -c "import cv2, mediapipe; assert cv2.__version__.startswith('4.14.') and hasattr(cv2.dnn, 'readNetFromCaffe') and hasattr(cv2.dnn, 'readNetFromDarknet'), cv2.__version__"
	@touch $(MP_STAMP)

mediapipe: $(MP_STAMP)

demo: $(STAMP)
	$(VENV)/bin/har demo

# The tests cover the MediaPipe backend on real photos, so they install the extra too.
test: $(MP_STAMP)
	$(PY) -m pytest

test-all: $(MP_STAMP)
	$(PY) -m pytest -m ""

BENCH_STAMP := $(VENV)/.installed-bench
$(BENCH_STAMP): $(MP_STAMP) benchmarks/requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check -r benchmarks/requirements.txt
	@touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	KERAS_BACKEND=torch $(PY) benchmarks/run_all.py

# JupyterLab on 127.0.0.1 (the venv's config adds --allow-root when run as root); same as `.venv/bin/jupyter lab`.
lab: $(STAMP)
	$(VENV)/bin/jupyter lab

ui: $(STAMP)
	$(VENV)/bin/mlflow ui --backend-store-uri sqlite:///mlruns/mlflow.db --default-artifact-root ./mlruns/artifacts --host 127.0.0.1 --port 5000

# Re-resolve the lock from pyproject.toml in a throw-away venv (see README).
lock:
	rm -rf /tmp/har-lock-venv && $(PYTHON) -m venv /tmp/har-lock-venv
	# protobuf<5 (and the last opentelemetry-proto that accepts it): MediaPipe 0.10.14 needs it
	/tmp/har-lock-venv/bin/pip install --quiet -e '.[test]' 'protobuf<5' 'opentelemetry-proto<1.28'
	{ echo "# Every package the README commands install, pinned. Regenerate with 'make lock'."; \
	  echo "# torch 2.13.0 is the CPU build that lies on the machines' disk (any other version downloads CUDA)."; \
	  /tmp/har-lock-venv/bin/pip freeze --exclude-editable | grep -v '^har-utils' | sed 's/^torch==2.13.0+cpu/torch==2.13.0/' | sort -f; } > environment.lock

clean-venv:
	rm -rf $(VENV)
