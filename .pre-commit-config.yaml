# Hooks run before each commit (install: see CONTRIBUTING.md). All are `repo: local` and run the tools
# environment.lock pins into .venv, so pre-commit downloads nothing and finds what `make lint` finds.
# (`language: unsupported` is pre-commit 4's name for "run this command as it is", formerly `system`.)
minimum_pre_commit_version: "4.4.0"
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check --fix
        entry: .venv/bin/python -m ruff check --fix --force-exclude
        language: unsupported
        types_or: [python, pyi, jupyter]
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/python -m ruff format --force-exclude
        language: unsupported
        types_or: [python, pyi, jupyter]
        require_serial: true
      - id: nbstripout
        name: strip notebook outputs (nbstripout)
        # --keep-id: the cell ids are committed; only outputs and execution counts go.
        entry: .venv/bin/nbstripout --keep-id
        language: unsupported
        types: [jupyter]
      - id: check-yaml
        name: check yaml
        entry: .venv/bin/python -c "import sys, yaml; [list(yaml.safe_load_all(open(f, encoding='utf-8'))) for f in sys.argv[1:]]"
        language: unsupported
        types: [yaml]
