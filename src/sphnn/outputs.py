"""Output folders and files that never lose what a user saved.

Every command that writes a folder (``sphnn train``, ``demo``, ``reproduce``)
builds its result in a temporary sibling ``.NAME.partial-XXXX`` and swaps it in
by rename only when the run succeeded, so

- a failing or interrupted run leaves the previous result untouched (and no
  temporary folder behind);
- ``--force`` replaces only a folder that sphnn wrote itself (it carries the
  marker `MARKER`, or holds only names the command writes), never files
  the run did not write;
- an output folder that contains one of the run's own inputs is refused before
  anything is read or written.

A single output file (``sphnn simulate --out``) is checked by
[`check_output_file`][sphnn.outputs.check_output_file] before the run and written atomically by
[`sphnn.trajectory.save_npz`][sphnn.trajectory.save_npz].
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

from .filemodes import honour_umask

MARKER = ".sphnn-output.json"


class OutputError(ValueError):
    """An output path that cannot (or must not) be written."""


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def _owned(folder: Path, known: Iterable[str]) -> tuple[bool, list[str]]:
    """Whether every entry of ``folder`` was written by sphnn (the marker, or only
    ``known`` names); the foreign names otherwise."""
    names = sorted(p.name for p in folder.iterdir())
    if MARKER in names:
        return True, []
    foreign = [n for n in names if n not in set(known)]
    return not foreign, foreign


def check_output_dir(out: str | os.PathLike, *, force: bool, inputs: Iterable = (),
                     known: Iterable[str] = (), option: str = "--out") -> Path:
    """Refuse an output folder that cannot be replaced safely (raises
    [`OutputError`][sphnn.outputs.OutputError] or ``FileExistsError`` naming ``option``)."""
    out = Path(out)
    for item in inputs:
        if item is not None and _inside(Path(item), out):
            raise OutputError(
                f"{option} {out} contains the run's input {item}; writing there would replace "
                f"it: choose an output folder that does not hold the inputs")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option} must be a folder, but {out} is a file")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{option} {out}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(f"{option} {out}: the folder {parent} is not writable")
            break
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise FileExistsError(f"{out} exists and is not empty; pass --force to replace it")
        owned, foreign = _owned(out, known)
        if not owned:
            shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
            raise OutputError(
                f"{option} {out} holds files sphnn did not write ({shown}); --force replaces "
                f"only a folder written by sphnn: choose another {option} or move them")
    return out


@contextlib.contextmanager
def staged_dir(out: str | os.PathLike, *, force: bool, inputs: Iterable = (),
               known: Iterable[str] = (), command: str = "sphnn", option: str = "--out"):
    """Yield a fresh temporary sibling of ``out`` to write into; on success swap
    it in for ``out`` (the old folder is removed only after the new one is in
    place), on any failure (``KeyboardInterrupt`` included) delete it and leave
    ``out`` as it was."""
    out = check_output_dir(out, force=force, inputs=inputs, known=known, option=option)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        work = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
        honour_umask(work, directory=True)  # mkdtemp makes 0700
    except OSError as err:
        raise OutputError(f"{option} {out}: cannot create a folder in {out.parent}: "
                          f"{err.strerror or err}") from err
    try:
        yield work
        files = sorted(str(p.relative_to(work)) for p in work.rglob("*") if p.is_file())
        (work / MARKER).write_text(json.dumps({"command": command, "files": files}, indent=1))
        swap_in(work, out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def swap_in(work: Path, out: Path) -> None:
    """Replace ``out`` by ``work`` with renames: at every instant one complete
    folder (old or new) is at ``out`` or beside it."""
    if not out.exists():
        os.rename(work, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    old.rmdir()
    os.rename(out, old)
    try:
        os.rename(work, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def staged_output(out: str = "out", force: str = "force", inputs: tuple[str, ...] = (),
                  known: Iterable[str] = (), command: str = "sphnn"):
    """Decorator form of [`staged_dir`][sphnn.outputs.staged_dir] for a function writing into the
    folder given by its argument ``out``: the function runs on the temporary folder
    (with ``force`` set, since that folder is empty) and ``Path`` values it
    returns that point into it are mapped to the final folder."""

    def wrap(fn):
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def inner(*args, **kwargs):
            bound = sig.bind(*args, **kwargs)
            bound.apply_defaults()
            final = Path(bound.arguments[out])
            ins = [bound.arguments.get(name) for name in inputs]
            with staged_dir(final, force=bool(bound.arguments.get(force)), inputs=ins,
                            known=known, command=command) as work:
                bound.arguments[out] = work
                result = fn(*bound.args, **bound.kwargs)
            return _remap(result, work, final)

        return inner

    return wrap


def _remap(obj, work: Path, final: Path):
    if isinstance(obj, Path) and _inside(obj, work):
        return final / obj.resolve().relative_to(work.resolve())
    if isinstance(obj, dict):
        return {k: _remap(v, work, final) for k, v in obj.items()}
    return obj


def check_output_file(path: str | os.PathLike, *, force: bool, suffix: str = ".npz",
                      inputs: Iterable = (), option: str = "--out") -> Path:
    """Refuse an output file path before a run: a folder, a wrong suffix, an
    existing file without ``force``, an input of the run, an unwritable folder."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{option} must be a {suffix} file, but {path} is a folder")
    if path.suffix != suffix:
        raise OutputError(f"{option} must end in {suffix}, got {str(path)!r}")
    for item in inputs:
        if item is not None and Path(item).resolve() == path.resolve():
            raise OutputError(f"{option} {path} is the run's own input; choose another name")
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; pass --force to overwrite it")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{option} {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(f"{option} {path}: the folder {parent} is not writable")
            break
    return path


__all__ = ["MARKER", "OutputError", "check_output_dir", "check_output_file", "staged_dir",
           "staged_output", "swap_in"]
