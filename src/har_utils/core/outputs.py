"""Output folders har_utils owns, and the one rule for replacing them (`--overwrite`).

Every output folder this project creates - a dataset (synth, import-*, extract), a recording, a
TAS export, an extraction work folder - holds MARKER (`.har_output.json`: its kind, the writer,
host and process). `--overwrite` / `overwrite=True` replaces an existing folder only when
`check_replaceable` finds

- an empty folder (nothing to lose), or
- the marker of the expected kind AND nothing but that kind's layout (LAYOUTS: the files and
  sub-folders the writer makes, and in those only the file names it writes), or
- a folder written by the previous version, which had no marker, when its layout is exactly a
  har dataset (`manifest.yaml` with `format: har-dataset/1`, `recordings/*.parquet`, `qa/`) or a
  har recording (`meta.json` with `format: har-recording/1`, camera.json, frames.csv,
  complete.json, `color/` and `depth/` of numbered frame files). A TAS export has no legacy
  acceptance: its layout is also that of a third-party TAS dataset (e.g. someone's Breakfast
  copy), which must never be deleted by a mistyped OUT; delete an old export by hand.

Anything else - a file, a symbolic link, another kind's marker, an unexpected file or folder
anywhere inside - is refused with a FileExistsError naming what was found. Deletion only ever
removes the output folder itself (never its parent or a link's target), and the hidden
temporaries of a killed writer (`.<name>.tmp-<host>-<pid>-*`) are removed by the next run only
when they hold this marker, were made on this host, and their process is gone.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shutil
import socket
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from .. import __version__

MARKER = ".har_output.json"

DATASET, RECORDING, TAS_EXPORT, EXTRACT_WORK = "har-dataset", "har-recording", "tas-export", "extract-work"
MODEL = "har-model"

# kind -> {top-level name pattern: None for a file, or the patterns of the files allowed in that folder}.
# Names starting with "." followed by a listed name and ".tmp-" are torn atomic writes and allowed too.
LAYOUTS: dict[str, dict[str, tuple[str, ...] | None]] = {
    DATASET: {"manifest.yaml": None, "recordings": ("*.parquet",), "qa": ("*_strip.png", "*_qa.avi", "*_qa.mp4")},
    RECORDING: {
        "meta.json": None,
        "camera.json": None,
        "frames.csv": None,
        "complete.json": None,
        "color": ("[0-9]*.jpg", "[0-9]*.png"),
        "depth": ("[0-9]*.png",),
    },
    TAS_EXPORT: {
        "mapping.txt": None,
        "groups.yaml": None,
        "har_dataset.yaml": None,
        "features": ("*.npy",),
        "groundTruth": ("*.txt",),
        "splits": ("*.bundle",),
    },
    EXTRACT_WORK: {
        "state.json": None,
        "done.json": None,
        "chunk_*.parquet": None,
        "*_strip.png": None,
        "*_qa.avi": None,
        "*_qa.mp4": None,
        "thumbs": ("row_*.png",),
    },
    MODEL: {"har_model.json": None, "weights.pt": None},  # models.model_file
}
# What a folder of the previous version (no marker) must hold to be accepted: file -> its 'format'.
_LEGACY = {
    DATASET: ("manifest.yaml", "har-dataset/1"),
    RECORDING: ("meta.json", "har-recording/1"),
    EXTRACT_WORK: ("state.json", None),
}


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname()) or "host"


def write_marker(folder: str | os.PathLike[str], kind: str) -> Path:
    """Write MARKER into `folder` (temporary name, then rename: never a torn marker)."""
    if kind not in LAYOUTS:
        raise ValueError(f"unknown output kind {kind!r} (known: {sorted(LAYOUTS)})")
    path = Path(folder) / MARKER
    tmp = path.with_name(f"{MARKER}.tmp-{os.getpid()}")
    tmp.write_text(
        json.dumps(
            {
                "kind": kind,
                "writer": f"har_utils {__version__}",
                "host": _host(),
                "pid": os.getpid(),
                "created": datetime.now(UTC).isoformat(timespec="seconds"),
            }
        )
        + "\n"
    )
    os.replace(tmp, path)
    return path


def read_marker(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The marker's content, None without a marker; an unreadable marker counts as foreign ({})."""
    path = Path(folder) / MARKER
    if not path.is_file() or path.is_symlink():
        return None
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


def _torn_temp(name: str, allowed: Mapping[str, object]) -> bool:
    # atomic_file's temporaries: ".<final name>.tmp-XXXX<suffix>"
    return (
        name.startswith(".")
        and ".tmp-" in name
        and any(fnmatch.fnmatchcase(name[1 : name.index(".tmp-")], pattern) for pattern in allowed)
    )


def _foreign_entries(folder: Path, kind: str, limit: int = 5) -> list[str]:
    """Entries of `folder` that `kind`'s writer never makes (at most `limit`), as paths relative to it."""
    layout = LAYOUTS[kind]
    found: list[str] = []
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        name = entry.name
        if name == MARKER:
            continue
        pattern = next((p for p in layout if fnmatch.fnmatchcase(name, p)), None)
        if entry.is_symlink():
            found.append(f"{name} (a symbolic link)")
        elif pattern is None:
            if not (entry.is_file() and _torn_temp(name, layout)):
                found.append(name + ("/" if entry.is_dir() else ""))
        elif layout[pattern] is None:
            if not entry.is_file():
                found.append(f"{name}/ (a folder where the layout has a file)")
        elif not entry.is_dir():
            found.append(f"{name} (a file where the layout has a folder)")
        else:
            inner = layout[pattern] or ()  # a tuple here: None (a file) was the branch above
            with os.scandir(entry.path) as listing:  # closed at the early break below, not at garbage collection
                subs = list(listing)
            for sub in subs:
                ok = (
                    sub.is_file()
                    and not sub.is_symlink()
                    and (
                        any(fnmatch.fnmatchcase(sub.name, p) for p in inner)
                        or _torn_temp(sub.name, {p: None for p in inner})
                    )
                )
                if not ok:
                    found.append(f"{name}/{sub.name}" + ("/" if sub.is_dir() else ""))
                    break
        if len(found) >= limit:
            break
    return found


def _legacy_format(folder: Path, kind: str) -> str | None:
    """Why a marker-less folder is not `kind`'s legacy layout, None when it is."""
    if kind not in _LEGACY:
        return f"it has no {MARKER} (only folders har_utils marked are replaced for this kind of output)"
    name, fmt = _LEGACY[kind]
    path = folder / name
    if not path.is_file():
        return f"it has no {MARKER} and no {name}"
    if fmt is None:
        return None
    text = path.read_text(errors="replace")
    try:  # a dataset manifest is YAML, a recording's meta.json is JSON (which YAML reads too)
        d = yaml.safe_load(text)
    except yaml.YAMLError:
        d = None
    if not isinstance(d, dict) or d.get("format") != fmt:
        return f"it has no {MARKER} and its {name} does not say format {fmt!r}"
    return None


def check_replaceable(target: str | os.PathLike[str], kind: str) -> None:
    """Raise FileExistsError naming what was found unless `target` may be replaced by an output of `kind`
    (module docstring); a missing `target` is fine."""
    target = Path(target)
    if kind not in LAYOUTS:
        raise ValueError(f"unknown output kind {kind!r} (known: {sorted(LAYOUTS)})")
    refuse = f"refusing to replace {target}"
    if target.is_symlink():
        raise FileExistsError(f"{refuse}: it is a symbolic link (to {os.readlink(target)}); remove it yourself")
    if not target.exists():
        return
    if not target.is_dir():
        raise FileExistsError(f"{refuse}: it is a file, not a {kind} folder")
    if not any(target.iterdir()):
        return
    marker = read_marker(target)
    if marker is not None and marker.get("kind") != kind:
        raise FileExistsError(
            f"{refuse}: its {MARKER} says {marker.get('kind')!r}, not {kind!r} "
            f"(a different kind of har_utils output, or a damaged marker)"
        )
    if marker is None:
        why = _legacy_format(target, kind)
        if why is not None:
            raise FileExistsError(
                f"{refuse}: it does not look like a {kind} folder written by har_utils ({why}); "
                f"delete it yourself or choose another output folder"
            )
    foreign = _foreign_entries(target, kind)
    if foreign:
        raise FileExistsError(
            f"{refuse}: it holds {', '.join(foreign)}, which a {kind} folder written by "
            f"har_utils does not; move them away or choose another output folder"
        )


def check_output(target: str | os.PathLike[str], overwrite: bool, kind: str) -> None:
    """The check every writer makes before it starts: `target` must not exist unless `overwrite`, and
    then it must be replaceable (check_replaceable)."""
    target = Path(target)
    if target.exists() or target.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{target} exists; pass overwrite=True (or --overwrite) to replace it")
        check_replaceable(target, kind)


def remove_output(target: str | os.PathLike[str], kind: str) -> None:
    """Delete `target` after check_replaceable allowed it (only the folder itself, links not followed)."""
    target = Path(target)
    check_replaceable(target, kind)
    if target.exists():
        shutil.rmtree(target)


def temp_prefix(target: Path) -> str:
    """Prefix of the hidden temporaries of `target` made by this process (host and pid in the name)."""
    return f".{target.name}.tmp-{_host()}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def clean_stale_temps(target: str | os.PathLike[str], kind: str) -> list[Path]:
    """Remove the hidden temporaries of `target` left by killed writers: marked with `kind`, made on
    this host by a process that no longer runs. Returns what was removed."""
    target = Path(target)
    parent = target.parent
    if not parent.is_dir():
        return []
    pattern = re.compile(re.escape(f".{target.name}.") + r"(?:tmp|old)-" + re.escape(_host()) + r"-(\d+)(?:-.*)?$")
    removed = []
    for entry in os.scandir(parent):
        m = pattern.match(entry.name)
        if not m or entry.is_symlink() or not entry.is_dir():
            continue
        pid = int(m.group(1))
        marker = read_marker(entry.path)
        if pid == os.getpid() or _alive(pid) or not marker or marker.get("kind") != kind:
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        removed.append(Path(entry.path))
    return removed


__all__ = [
    "DATASET",
    "EXTRACT_WORK",
    "LAYOUTS",
    "MARKER",
    "MODEL",
    "RECORDING",
    "TAS_EXPORT",
    "check_output",
    "check_replaceable",
    "clean_stale_temps",
    "read_marker",
    "remove_output",
    "temp_prefix",
    "write_marker",
]
