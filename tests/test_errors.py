"""One error hierarchy: every exception class har_utils defines derives from core.errors.HarError
and keeps the built-in base it had, so callers' `except ValueError` (or RuntimeError, ImportError,
FileNotFoundError) keep working while the CLI tells a user's mistake (HarError) from a bug."""

from __future__ import annotations

import ast
import builtins
import importlib
import inspect
import pkgutil
from pathlib import Path

import har_utils
from har_utils.core.errors import HarError

# Not errors, so deliberately outside HarError: a signal turned into an exception and a warning.
NOT_ERRORS = {
    "har_utils.experiments.mlflow_io.RunKilled",  # BaseException like KeyboardInterrupt: SIGTERM ends a run
    "har_utils.experiments.model_io.TrustedPickleWarning",
}
BUILTIN_EXCEPTIONS = {n for n, v in vars(builtins).items() if inspect.isclass(v) and issubclass(v, BaseException)}
PACKAGE = Path(har_utils.__file__).parent


def _exception_classes() -> dict[str, type]:
    found = {}
    for info in pkgutil.walk_packages(har_utils.__path__, "har_utils."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == module.__name__:
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


def test_every_exception_class_of_har_utils_is_a_har_error_with_its_builtin_base():
    found = _exception_classes()
    assert set(NOT_ERRORS) <= set(found), "a NOT_ERRORS entry no longer exists; drop it from the list"
    errors = {name: cls for name, cls in found.items() if name not in NOT_ERRORS and cls is not HarError}
    # the issue counted 27 when the hierarchy was introduced; fewer means the walk missed modules
    assert len(errors) >= 27, sorted(errors)
    outside = sorted(name for name, cls in errors.items() if not issubclass(cls, HarError))
    assert not outside, f"derive these from core.errors.HarError (keeping their built-in base): {outside}"
    # the built-in base (ValueError, RuntimeError, ...) is what callers already catch
    no_builtin = sorted(
        name
        for name, cls in errors.items()
        if not any(b.__module__ == "builtins" and b not in (Exception, BaseException, object) for b in cls.__mro__)
    )
    assert not no_builtin, f"keep a built-in base next to HarError: {no_builtin}"


def test_no_exception_class_is_defined_where_the_module_walk_cannot_see_it():
    """A class statement inside a function or class body escapes the walk above; keep errors at module level."""
    hidden = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top = {id(node) for node in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and id(node) not in top:
                bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
                if bases & BUILTIN_EXCEPTIONS or any(b.endswith(("Error", "Exception")) for b in bases):
                    hidden.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name}")
    assert not hidden, hidden


def test_har_error_subclasses_are_still_caught_as_their_builtin_base():
    from har_utils.core.scheme_strings import SpecError
    from har_utils.importers.tas import TASError
    from har_utils.perception.pose_openpose_dnn import OpenPoseModelMissing

    for cls, base in [(TASError, ValueError), (SpecError, ValueError), (OpenPoseModelMissing, OSError)]:
        try:
            raise cls("x")
        except base as e:
            assert isinstance(e, HarError)


def _har(capsys, *argv):
    from har_utils.cli import main

    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_the_cli_shows_a_har_error_in_one_line_and_a_bug_with_its_traceback(tmp_path, monkeypatch, capsys):
    from har_utils.core import dataset
    from har_utils.core.dataset import DatasetError

    def broken(path, **_):
        raise DatasetError(f"{path}: manifest.json names no recordings")

    monkeypatch.setattr(dataset, "read_dataset", broken)
    code, err = _har(capsys, "info", tmp_path)
    assert code == 2 and err == f"har info: error: {tmp_path}: manifest.json names no recordings\n"

    def buggy(path, **_):
        raise ValueError("an internal invariant broke")  # a ValueError that is no HarError is a bug now

    monkeypatch.setattr(dataset, "read_dataset", buggy)
    code, err = _har(capsys, "info", tmp_path)
    assert code == 1 and "Traceback (most recent call last)" in err and "in buggy" in err
    assert err.rstrip().splitlines()[-1] == (
        'har info: this is a bug in har_utils, please report it with the traceback above (CONTRIBUTING.md, "Errors")'
    )


def test_the_cli_names_the_file_of_an_os_error(tmp_path, monkeypatch, capsys):
    from har_utils.core import dataset

    def full(path, **_):
        raise OSError(28, "No space left on device", str(tmp_path / "features.parquet"))

    monkeypatch.setattr(dataset, "read_dataset", full)
    code, err = _har(capsys, "info", tmp_path)
    assert code == 2 and err == f"har info: error: {tmp_path / 'features.parquet'}: No space left on device\n"


def test_a_wrapped_error_keeps_its_cause_and_a_restated_one_drops_it(tmp_path):
    import json

    import pytest

    from har_utils.core.labels import SegmentsError, read_segments
    from har_utils.models.model_file import ModelFileError, read_model_manifest

    (tmp_path / "har_model.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON") as e:
        read_model_manifest(tmp_path)
    assert isinstance(e.value.__cause__, json.JSONDecodeError)  # from e: where the parser gave up
    with pytest.raises(SegmentsError, match="segments file not found") as e:
        read_segments(tmp_path / "missing.csv")
    assert e.value.__cause__ is None and e.value.__suppress_context__  # from None: the message says it all


def test_user_mistakes_that_used_to_be_bare_value_errors_stay_one_line_errors(tiny_ech, mlflow_store, tmp_path, capsys):
    cases = [
        (["train", tiny_ech.path, "--model", "fnn", "--features", "2d", "--seeds", "a,b"], "seeds must be integers"),
        (["train", tiny_ech.path, "--model", "lstm3s", "--features", "2d"], "needs two feature groups"),
        (["train", tiny_ech.path, "--model", "fnn", "--features", "2d", "--split", "kfold:x"], "expected a number"),
        (["importance", "--run-id", "0" * 32], f"no MLflow run '{'0' * 32}'"),
        (["record", "synthetic:ech", tmp_path / "rec", "--duration", "-1"], "duration_s must be > 0"),
        (
            ["import-csv", tmp_path / "none.csv", tmp_path / "out", "--fps", "10"],
            f"{tmp_path / 'none.csv'}: No such file or directory",
        ),
    ]
    for argv, message in cases:
        code, err = _har(capsys, *argv)
        assert code == 2 and message in err and "Traceback" not in err and len(err.splitlines()) == 1, (argv, err)
