"""Writing results: JSON summaries, CSV and MAT time series. Nothing is overwritten
silently outside the output directory the user names.

A command's outputs are one set: `check_out` tests --out before any work (creating
nothing), and `output_set` writes the set into a temporary directory beside --out and
renames it into place, so a reader sees the old set or the new set, never a mix, and a
failed or interrupted run leaves nothing behind."""
from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path

import numpy as np
import scipy.io

from ..errors import InputError


#: File types an existing --out directory may hold to be replaced by a new set (what the
#: commands write); anything else there (sub-directories, other files) is refused.
OUTPUT_SUFFIXES = (".json", ".csv", ".mat", ".png", ".toml", ".txt")


def check_out(path, what="--out") -> Path:
    """`path` as an output directory to (re)place, checked and created nothing: not empty,
    not an existing file, an existing directory holding only a previous output set (files
    of `OUTPUT_SUFFIXES`), and its nearest existing parent a writable directory."""
    if str(path).strip() == "":
        raise InputError(f"{what} is empty; name an output directory")
    p = Path(path)
    if p.exists() or p.is_symlink():
        if not p.is_dir() or p.is_symlink():
            raise InputError(f"{what} {p} exists and is not a directory")
        if p.resolve() == Path.cwd().resolve():
            raise InputError(f"{what} {p} is the current directory; name a sub-directory")
        foreign = sorted(e.name for e in p.iterdir()
                         if not (e.is_file() and not e.is_symlink()
                                 and e.suffix.lower() in OUTPUT_SUFFIXES))
        if foreign:
            raise InputError(f"{what} {p} holds {', '.join(foreign[:3])}"
                             f"{' ...' if len(foreign) > 3 else ''}, which barrel-ocp does not "
                             "write; it replaces the whole directory: name a new or empty one")
    parent = p.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{what} {p}: cannot write in {parent} (not a writable directory)")
    return p


@contextlib.contextmanager
def output_set(path, what="--out"):
    """Context manager yielding a temporary directory beside `path` to write a run's
    files into; on success it replaces `path` (SIGINT held off during the two renames),
    on any error or interrupt it is removed and `path` left as it was. Write errors
    (read-only or full disk) become InputError naming the directory."""
    p = check_out(path, what)
    parent = p.absolute().parent
    made = []                                    # parents created here, removed on failure
    for d in reversed([parent, *parent.parents]):
        if not d.exists():
            try:
                d.mkdir()
            except OSError as e:
                _remove_dirs(made)
                raise InputError(f"{what} {p}: cannot create {d} ({e.strerror})") from None
            made.append(d)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{p.name}.", suffix=".new", dir=parent))
        os.chmod(tmp, 0o777 & ~_umask())
    except OSError as e:
        _remove_dirs(made)
        raise InputError(f"{what} {p}: cannot write in {parent} ({e.strerror})") from None
    try:
        try:
            yield tmp
        except OSError as e:
            raise InputError(f"{what} {p}: cannot write {e.filename or tmp} "
                             f"({e.strerror})") from None
        with _sigint_held():
            if p.exists():
                old = parent / f".{p.name}.{tmp.name.rsplit('.', 2)[-2]}.old"
                os.rename(p, old)
                try:
                    os.rename(tmp, p)
                except OSError:
                    os.rename(old, p)               # the old set back in place
                    raise
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, p)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_dirs(made)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _remove_dirs(made):
    for d in reversed(made):
        with contextlib.suppress(OSError):
            d.rmdir()


@contextlib.contextmanager
def _sigint_held():
    """SIGINT blocked in the main thread while the old output set is swapped for the new
    one, so the swap is not cut between its renames. A SIGINT that arrives meanwhile comes
    after the run's outputs are complete; it is taken (the command then ends as done)."""
    main = threading.current_thread() is threading.main_thread()
    if main:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        if main:
            if signal.SIGINT in signal.sigpending():
                signal.sigwait({signal.SIGINT})
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def out_dir(path) -> Path:
    """`path` as an output directory, created now (for scripts; the commands use
    `output_set`)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"--out {p} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create output directory {p}: {e.strerror}") from None
    return p


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def dumps(obj) -> str:
    return json.dumps(_clean(obj), indent=2)


def write_json(path, obj):
    Path(path).write_text(dumps(obj) + "\n", encoding="utf-8")


def write_csv(path, columns: dict):
    """columns: {header: 1-D array or list of str}."""
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    n = len(cols[0])
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for i in range(n):
            f.write(",".join(c[i] if c.dtype.kind in "US" else f"{c[i]:.10g}" for c in cols) + "\n")


def write_mat(path, columns: dict):
    """MATLAB v5 file with one variable per column (names made MATLAB-safe)."""
    safe = {}
    for k, v in columns.items():
        key = "".join(ch if ch.isalnum() else "_" for ch in k).strip("_")[:63]
        if not key[0].isalpha():
            key = "v_" + key
        safe[key] = np.asarray(v) if np.asarray(v).dtype.kind not in "US" else np.asarray(v, dtype=object)
    _savemat(path, safe)


#: The MAT files' 116-byte header text: fixed, so identical runs write identical files
#: (scipy's default carries the time of writing).
MAT_HEADER = "MATLAB 5.0 MAT-file, written by barrel-ocp"


def _savemat(path, variables):
    """scipy.io.savemat (v5, compressed) with the fixed header text `MAT_HEADER` (the
    header's first 116 bytes; the rest of the file is deterministic), written to a
    temporary file beside `path` and renamed onto it."""
    buf = io.BytesIO()
    scipy.io.savemat(buf, variables, do_compression=True)
    data = bytearray(buf.getvalue())
    data[:116] = MAT_HEADER.encode("ascii").ljust(116)
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.absolute().parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def mat_path(path, what: str = "--export") -> Path:
    """`path` as a MAT file to write: it must end in .mat and its directory exist."""
    p = Path(path)
    if p.suffix.lower() != ".mat":
        raise InputError(f"{what} {p}: the file name must end in .mat (MATLAB v5 format)")
    if not p.parent.is_dir():
        raise InputError(f"{what} {p}: directory {p.parent} does not exist")
    if p.is_dir():
        raise InputError(f"{what} {p} is a directory")
    return p


def write_mat_variables(path, variables: dict, what: str = "--export") -> Path:
    """A MATLAB v5 file of the named variables as they are (matrices, row vectors, strings
    as char arrays, object arrays of str as cell arrays); an existing file is replaced."""
    p = mat_path(path, what)
    try:
        _savemat(p, variables)
    except OSError as e:
        raise InputError(f"{what} {p}: cannot write ({e.strerror})") from None
    return p
