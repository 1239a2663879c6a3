"""Write files and folders so that a crash never leaves a half-written one looking complete.

Everything is built under a temporary sibling name and renamed into place at the end
(rename is atomic within one file system); on any error the temporary is removed and
what was there before is untouched.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .outputs import check_output, clean_stale_temps, temp_prefix, write_marker


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _as_if_created_normally(path: str | os.PathLike[str], directory: bool = False) -> None:
    # mkstemp/mkdtemp create private (0600/0700) entries; give the final file or folder the
    # permissions an ordinary open()/mkdir() would, so reports and datasets stay readable to others
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path`; it replaces `path` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        _as_if_created_normally(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding=encoding)
    return Path(path)


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike[str], overwrite: bool = False, *, kind: str) -> Iterator[Path]:
    """Yield a temporary sibling folder of `target`; it becomes `target` only if the block succeeds.

    An existing `target` is replaced only when `overwrite` is true and outputs.check_replaceable
    accepts it as an output of `kind` (checked before and after the block, in case another process
    created it meanwhile). The temporary carries the outputs.MARKER of `kind` from the start, so the
    temporaries of a killed writer are recognised and removed by the next run (outputs.clean_stale_temps).
    """
    target = Path(target)
    check_output(target, overwrite, kind)
    target.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(target, kind)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(target), dir=target.parent))
    try:
        write_marker(tmp, kind)
        yield tmp
        _as_if_created_normally(tmp, directory=True)
        if target.exists() or target.is_symlink():
            if not overwrite:
                raise FileExistsError(f"{target} appeared while it was being written; pass overwrite=True")
            check_output(target, overwrite, kind)
            old = target.with_name(temp_prefix(target).replace(".tmp-", ".old-", 1).rstrip("-"))
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
