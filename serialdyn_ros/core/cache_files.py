"""
Check the files of the model cache before trusting them, and remove what dead stores left.

=====================  ==============================================================
Function               Meaning
=====================  ==============================================================
``private_problem``    why a stat result is not a private file/directory of ours
``path_problem``       the same for a path, refusing symbolic links
``prepare_root``       create the cache root (mode 0700), or say why it is unusable
``read_limited``       read a private file of at most ``limit`` bytes (no link)
``remove_leftovers``   remove ``.tmp-<pid>-*`` / ``.trash-<pid>-*`` of dead stores
=====================  ==============================================================
"""

from __future__ import annotations

import os
import shutil
import stat
import time
from typing import Any, List, Optional

# A temporary directory whose creator is alive is left alone unless it is this old (seconds).
LEFTOVER_AGE = 3600.0


class CacheError(RuntimeError):
    """Raise when a cache directory cannot be used."""


def private_problem(st: os.stat_result, kind: str) -> Optional[str]:
    """Return why a stat result is not a private file/dir of ours, or None if it is."""
    if kind == 'dir' and not stat.S_ISDIR(st.st_mode):
        return 'not a directory'
    if kind == 'file' and not stat.S_ISREG(st.st_mode):
        return 'not a regular file'
    if st.st_uid != os.geteuid():
        return f'owned by uid {st.st_uid}, not {os.geteuid()}'
    if st.st_mode & 0o022:
        return f'writable by group or others (mode {stat.S_IMODE(st.st_mode):o})'
    return None


def path_problem(path: str, kind: str) -> Optional[str]:
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f'{exc.strerror or exc}'
    if stat.S_ISLNK(st.st_mode):
        return 'a symbolic link'
    return private_problem(st, kind)


def prepare_root(cache_dir: str) -> str:
    """Create ``cache_dir`` (mode 0700) if needed and return why it is unusable, or ''."""
    try:
        os.makedirs(cache_dir, mode=0o700, exist_ok=True)
    except OSError as exc:
        return f'cannot create {cache_dir}: {exc.strerror or exc}'
    problem = path_problem(cache_dir, 'dir')
    if problem:
        return f'cache directory {cache_dir} is {problem}'
    try:
        st = os.lstat(cache_dir)
        if stat.S_IMODE(st.st_mode) & 0o077:
            os.chmod(cache_dir, 0o700)
    except OSError as exc:
        return f'cannot restrict {cache_dir} to mode 0700: {exc.strerror or exc}'
    return ''


def read_limited(path: str, limit: int) -> bytes:
    flags = os.O_RDONLY | getattr(os, 'O_NOFOLLOW', 0)
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        problem = private_problem(st, 'file')
        if problem:
            raise CacheError(f'{os.path.basename(path)} is {problem}')
        if st.st_size > limit:
            raise CacheError(f'{os.path.basename(path)} is larger than {limit} bytes')
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            total += len(chunk)
            if total > limit:
                raise CacheError(f'{os.path.basename(path)} is larger than {limit} bytes')
            chunks.append(chunk)
        return b''.join(chunks)
    finally:
        os.close(fd)


def is_hex(text: Any, length: int = 64) -> bool:
    return (isinstance(text, str) and len(text) == length
            and all(c in '0123456789abcdef' for c in text))


def process_alive(pid: int) -> bool:
    """Return whether a process ``pid`` exists (one of another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_leftovers(cache_dir: str) -> List[str]:
    """
    Remove temporary ``.tmp-*`` / ``.trash-*`` directories of dead stores; return their names.

    A directory named ``.tmp-<pid>-...`` whose process is gone, or one older than
    :data:`LEFTOVER_AGE` (or without a pid in its name and older than a minute), is left
    from an interrupted store.  Only directories owned by this user are touched.
    """
    removed = []
    try:
        names = os.listdir(cache_dir)
    except OSError:
        return removed
    now = time.time()
    for name in names:
        if not name.startswith(('.tmp-', '.trash-')):
            continue
        path = os.path.join(cache_dir, name)
        try:
            st = os.lstat(path)
        except OSError:
            continue
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid():
            continue
        pid_text = name.split('-', 2)[1]
        age = now - st.st_mtime
        if not pid_text.isdigit():
            stale = age > 60.0
        elif int(pid_text) == os.getpid():
            stale = False
        else:
            stale = not process_alive(int(pid_text)) or age > LEFTOVER_AGE
        if stale:
            shutil.rmtree(path, ignore_errors=True)
            if not os.path.lexists(path):
                removed.append(name)
    return removed
