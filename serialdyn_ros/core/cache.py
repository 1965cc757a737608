r"""
Keep compiled models on disk, keyed by a content hash, and load them back only after checks.

An entry is a directory ``<cache_dir>/<key>/`` holding the generated C source
(``model.c``), the shared library compiled from it (``model.so``) and ``manifest.json``
(what the library computes: coordinates, parameters, array layout, and the SHA-256 of both
files).  The key is

.. math::

    \mathrm{key} = \mathrm{SHA256}(\text{description}, \text{method}, \text{backend},
                   \text{code version}, \text{compiler}, \text{optimisation},
                   \text{target flags})

where the description is the parsed :class:`~serialdyn_ros.core.description.System` written
canonically (so comments, key order and the file's path do not matter) and the code
version hashes the sources of :mod:`serialdyn_ros.core` and the symengine version.

The manifest records how the library was compiled (``compile``: optimisation level, target
flags, a note when the build degraded) and carries the SHA-256 of its own canonical JSON
(``manifest_sha256``), so an edited manifest is a miss; its ``info`` is also checked field by
field against the description (:func:`serialdyn_ros.core.model_info.info_mismatch`).

Nothing read from the cache is evaluated as code or expression text: the manifest is JSON
whose fields are type-checked, and the library is loaded (ctypes) only when the cache
directory, the entry and its files are owned by this user, not writable by others, not
symbolic links, and the library's bytes hash to the manifest's value.  The verified bytes
are copied to a private temporary file which is what gets loaded, so the checked and the
loaded file are the same (:mod:`serialdyn_ros.core.backends.c`).  Any failed check means a
miss: the entry is ignored and rebuilt (a foreign-owned entry is never touched).  Temporary
``.tmp-<pid>-*`` and ``.trash-<pid>-*`` directories left by a process that died while storing
are removed the next time a process uses the cache directory.

====================  ============================================================
Name                  Meaning
====================  ============================================================
``cache_dir``         root directory (mode 0700), default :func:`default_cache_dir`
``key``               64 hex digits, the entry's directory name
``status``            ``hit``, ``stored``, ``rebuilt``, ``unwritable``, ``untrusted``
====================  ============================================================
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import platform
import shutil
import stat
import tempfile
import threading
from typing import Any, Dict, List, Mapping, Optional, Set, Tuple

import symengine as se

from . import codegen, compiler
from .cache_files import (CacheError, is_hex, path_problem, prepare_root, read_limited,
                          remove_leftovers)

FORMAT = 'serialdyn_ros-model-cache-2'
MANIFEST = 'manifest.json'
SOURCE = 'model.c'
LIBRARY = 'model.so'
MAX_MANIFEST_BYTES = 1 << 20
MAX_LIBRARY_BYTES = 256 << 20
MAX_SOURCE_BYTES = 256 << 20
_CORE_DIR = os.path.dirname(os.path.abspath(__file__))
# The modules whose code decides what a compiled model computes (the description itself is
# part of the key through its canonical form).
CODE_FILES = ('arm.py', 'compose.py', 'direct.py', 'kinematics.py', 'modes.py', 'model.py',
              'symbolic.py', 'expressions.py', 'codegen.py', 'c_runtime.py', 'compiler.py',
              'model_info.py', os.path.join('backends', 'c.py'), 'compose_numeric.py',
              'staged.py', os.path.join('backends', 'composed.py'), 'recursive.py',
              os.path.join('backends', 'recursive.py'))


def default_cache_dir() -> str:
    """Return ``$XDG_CACHE_HOME/serialdyn_ros`` (``~/.cache/serialdyn_ros`` by default)."""
    base = os.environ.get('XDG_CACHE_HOME', '')
    if not base or not os.path.isabs(base):
        base = os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'serialdyn_ros')


# -- keys ---------------------------------------------------------------------------------------
def _canonical(value: Any) -> Any:
    """Return a JSON-ready canonical form of a description object."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {'__type__': type(value).__name__}
        for f in dataclasses.fields(value):
            if f.name in ('source', 'warnings'):    # where it came from, what was noted
                continue
            out[f.name] = _canonical(getattr(value, f.name))
        return out
    if isinstance(value, se.Basic):
        return {'__expr__': str(value), '__kind__': type(value).__name__}
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda i: str(i[0]))}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return {'__int__': str(value)}
    if isinstance(value, float):
        return {'__float__': repr(value)}
    return {'__repr__': type(value).__name__ + ':' + repr(value)}


def description_fingerprint(system) -> str:
    """Return the SHA-256 of the canonical form of a system description."""
    text = json.dumps(_canonical(system), sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()


_CODE_VERSION: Optional[str] = None


def code_version() -> str:
    """Return a hash of the deriving sources, the code generator's flags, symengine, the CPU."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        digest = hashlib.sha256()
        for name in CODE_FILES:
            if os.path.exists(os.path.join(_CORE_DIR, name)):
                digest.update(name.encode() + b'\0')
                with open(os.path.join(_CORE_DIR, name), 'rb') as handle:
                    digest.update(handle.read())
        digest.update(f'{codegen.CODEGEN_VERSION}|{compiler.COMPILE_FLAGS}|'
                      f'{compiler.TUNING_FLAGS}|{compiler.ALLOCATOR_FLAGS}|{se.__version__}|'
                      f'{platform.machine()}|'
                      f'{_cpu_flags()}'.encode())
        _CODE_VERSION = digest.hexdigest()
    return _CODE_VERSION


def _cpu_flags() -> str:
    """Return the CPU's feature flags (``-march=native`` code depends on them)."""
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as handle:
            for line in handle:
                if line.startswith('flags'):
                    return hashlib.sha256(line.encode()).hexdigest()[:16]
    except OSError:
        pass
    return platform.processor()


def compiler_identity(compiler_path: Optional[str] = None) -> str:
    """Return the compiler's resolved path, size and mtime (a cheap identity)."""
    path = compiler_path or compiler.find_compiler()
    if path is None:
        return 'none'
    real = os.path.realpath(path)
    try:
        info = os.stat(real)
    except OSError:
        return real
    return f'{real}|{info.st_size}|{int(info.st_mtime)}'


def cache_key(system, method: str, backend: str,
              optimisation: str = compiler.OPTIMISATION) -> str:
    """Return the key of ``system`` by ``method`` for ``backend``, built at ``optimisation``."""
    parts = [FORMAT, description_fingerprint(system), method, backend, code_version(),
             compiler_identity(), optimisation, ' '.join(compiler.TUNING_FLAGS), _cpu_flags()]
    return hashlib.sha256('\n'.join(parts).encode()).hexdigest()


def compile_json(result: compiler.CompileResult) -> Dict[str, Any]:
    """Return the manifest's ``compile`` field for a compile result."""
    return {'optimisation': result.optimisation, 'flags': list(result.flags),
            'note': result.note}


def compile_result(manifest: Mapping[str, Any]) -> compiler.CompileResult:
    """Return how an entry's library was compiled, from its (verified) manifest."""
    doc = manifest['compile']
    return compiler.CompileResult('', str(doc['optimisation']),
                                 tuple(str(f) for f in doc['flags']), str(doc['note']))


def manifest_digest(doc: Mapping[str, Any]) -> str:
    """Return the SHA-256 of a manifest's canonical JSON without its own digest field."""
    body = {k: v for k, v in doc.items() if k != 'manifest_sha256'}
    return hashlib.sha256(json.dumps(body, sort_keys=True,
                                     separators=(',', ':')).encode()).hexdigest()


def read_manifest(entry: str) -> Dict[str, Any]:
    """Return an entry's manifest, checked for form (raise :class:`CacheError` otherwise)."""
    problem = path_problem(entry, 'dir')
    if problem:
        raise CacheError(f'entry is {problem}')
    raw = read_limited(os.path.join(entry, MANIFEST), MAX_MANIFEST_BYTES)
    try:
        doc = json.loads(raw.decode('utf-8'))
    except (UnicodeDecodeError, ValueError) as exc:
        raise CacheError(f'manifest is not valid JSON: {exc}') from None
    if not isinstance(doc, dict) or doc.get('format') != FORMAT:
        raise CacheError('manifest has another format')
    files = doc.get('files')
    if (not isinstance(files, dict) or not is_hex(files.get(SOURCE))
            or not is_hex(files.get(LIBRARY))):
        raise CacheError("manifest lacks the files' SHA-256")
    if not is_hex(doc.get('key')) or not isinstance(doc.get('info'), dict):
        raise CacheError('manifest lacks key or info')
    if doc.get('manifest_sha256') != manifest_digest(doc):
        raise CacheError('manifest does not match its SHA-256 (edited?)')
    built = doc.get('compile')
    if (not isinstance(built, dict) or not isinstance(built.get('optimisation'), str)
            or not isinstance(built.get('flags'), list)
            or not all(isinstance(f, str) for f in built['flags'])
            or not isinstance(built.get('note'), str)):
        raise CacheError('manifest lacks how the library was compiled')
    return doc


@dataclasses.dataclass
class Loaded:
    """Hold the result of a cache look-up (``library``: the verified bytes on a hit)."""

    status: str
    note: str = ''
    manifest: Optional[Dict[str, Any]] = None
    library: Optional[bytes] = None


_swept: Set[str] = set()
_swept_lock = threading.Lock()


def _sweep_once(cache_dir: str) -> None:
    """Remove leftovers the first time this process uses ``cache_dir``."""
    real = os.path.realpath(cache_dir)
    with _swept_lock:
        if real in _swept:
            return
        _swept.add(real)
    if path_problem(cache_dir, 'dir') is None:
        remove_leftovers(cache_dir)


def load(cache_dir: str, key: str) -> Loaded:
    """
    Look ``key`` up in ``cache_dir``.

    Return ``Loaded('hit', manifest=..., library=<verified bytes>)``, or a miss
    (``absent``, ``invalid``, ``untrusted``, ``unusable``) whose ``note`` says why.
    """
    root_problem = path_problem(cache_dir, 'dir')
    if root_problem:
        if not os.path.lexists(cache_dir):
            return Loaded('absent', 'no cache directory yet')
        return Loaded('unusable', f'cache directory {cache_dir} is {root_problem}')
    _sweep_once(cache_dir)
    entry = os.path.join(cache_dir, key)
    if not os.path.lexists(entry):
        return Loaded('absent', 'no entry')
    try:
        st = os.lstat(entry)
        if stat.S_ISLNK(st.st_mode) or st.st_uid != os.geteuid():
            return Loaded('untrusted', f'entry {entry} is a link or owned by someone else')
        manifest, library = _verified(entry, key)
    except (CacheError, OSError, KeyError) as exc:
        return Loaded('invalid', f'entry {key[:12]} ignored: {exc}')
    return Loaded('hit', f'loaded {key[:12]} from {cache_dir}', manifest, library)


def _verified(entry: str, key: str) -> Tuple[Dict[str, Any], bytes]:
    """Return (manifest, library bytes) of an entry whose every check passes."""
    manifest = read_manifest(entry)
    if manifest['key'] != key:
        raise CacheError('manifest key does not match the entry')
    library = read_limited(os.path.join(entry, LIBRARY), MAX_LIBRARY_BYTES)
    if hashlib.sha256(library).hexdigest() != manifest['files'][LIBRARY]:
        raise CacheError('library does not match its SHA-256')
    source = read_limited(os.path.join(entry, SOURCE), MAX_SOURCE_BYTES)
    if hashlib.sha256(source).hexdigest() != manifest['files'][SOURCE]:
        raise CacheError('source does not match its SHA-256')
    return manifest, library


def _valid_entry(entry: str, key: str) -> bool:
    try:
        _verified(entry, key)
    except (CacheError, OSError, KeyError):
        return False
    return True


def remove_entry(cache_dir: str, key: str) -> bool:
    """Remove the entry ``key`` if it is ours (a directory, not a link); return True if so."""
    entry = os.path.join(cache_dir, key)
    try:
        st = os.lstat(entry)
    except OSError:
        return False
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid():
        return False
    # Moved aside first, so that a reader sees the whole entry or none of it.
    if _move_aside(cache_dir, entry):
        shutil.rmtree(entry, ignore_errors=True)
    return not os.path.lexists(entry)


def _move_aside(cache_dir: str, entry: str) -> str:
    """Move ``entry`` out of the way and delete it; return why that failed, or ''."""
    try:
        trash = tempfile.mkdtemp(prefix=f'.trash-{os.getpid()}-', dir=cache_dir)
    except OSError as exc:
        return str(exc.strerror or exc)
    try:
        os.rename(entry, os.path.join(trash, 'old'))
    except OSError as exc:
        return str(exc.strerror or exc)
    finally:
        shutil.rmtree(trash, ignore_errors=True)
    return ''


def store(cache_dir: str, key: str, source: codegen.GeneratedSource, library: str,
          meta: Mapping[str, Any]) -> Tuple[str, str]:
    """
    Write an entry for ``key`` (replacing an invalid one of ours); return (status, note).

    ``status`` is ``stored``, ``rebuilt`` (an invalid entry was replaced), ``kept`` (another
    process stored it first) or ``unwritable``/``untrusted`` (nothing written).
    """
    problem = prepare_root(cache_dir)
    if problem:
        return 'unwritable', problem
    entry = os.path.join(cache_dir, key)
    try:
        with open(library, 'rb') as handle:
            library_bytes = handle.read()
        text = source.text.encode()
        manifest = dict(meta)
        manifest.update({
            'format': FORMAT, 'key': key,
            'created': datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec='seconds'),
            'files': {SOURCE: hashlib.sha256(text).hexdigest(),
                      LIBRARY: hashlib.sha256(library_bytes).hexdigest()}})
        manifest['manifest_sha256'] = manifest_digest(manifest)
        _sweep_once(cache_dir)
        tmp = tempfile.mkdtemp(prefix=f'.tmp-{os.getpid()}-', dir=cache_dir)
        for name, data, mode in ((SOURCE, text, 0o600), (LIBRARY, library_bytes, 0o700),
                                 (MANIFEST, json.dumps(manifest, indent=1).encode(), 0o600)):
            path = os.path.join(tmp, name)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
            with os.fdopen(fd, 'wb') as handle:
                handle.write(data)
    except OSError as exc:
        return 'unwritable', f'cannot write to {cache_dir}: {exc.strerror or exc}'
    status = 'stored'
    if os.path.lexists(entry):
        st = os.lstat(entry)
        if stat.S_ISLNK(st.st_mode) or st.st_uid != os.geteuid():
            shutil.rmtree(tmp, ignore_errors=True)
            return 'untrusted', f'entry {entry} is a link or not ours: left alone'
        problem = _move_aside(cache_dir, entry)
        if problem:
            shutil.rmtree(tmp, ignore_errors=True)
            if _valid_entry(entry, key):
                return 'kept', f'entry {key[:12]} was stored by another process'
            return 'unwritable', (f'cannot replace the invalid entry {key[:12]} in '
                                  f'{cache_dir}: {problem}; built in memory')
        status = 'rebuilt'
    try:
        os.rename(tmp, entry)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if _valid_entry(entry, key):
            return 'kept', f'entry {key[:12]} was stored by another process'
        return 'unwritable', (f'cannot store entry {key[:12]} in {cache_dir}: '
                              f'{exc.strerror or exc}; built in memory')
    return status, f'stored {key[:12]} in {cache_dir}'


# -- listing ------------------------------------------------------------------------------------
def _size(path: str) -> int:
    total = 0
    for name in (MANIFEST, SOURCE, LIBRARY):
        try:
            total += os.lstat(os.path.join(path, name)).st_size
        except OSError:
            pass
    return total


def list_entries(cache_dir: Optional[str] = None) -> List[Dict[str, Any]]:
    """
    Return one dictionary per entry of the cache.

    Keys: key, path, valid, note, bytes, and from the manifest (when readable) system,
    method, backend, created, coordinates, optimisation (the level the library was built
    at: ``-O0`` after a fallback).
    """
    root = cache_dir or default_cache_dir()
    if not os.path.isdir(root):
        return []
    out = []
    for name in sorted(os.listdir(root)):
        if not is_hex(name):
            continue
        path = os.path.join(root, name)
        item: Dict[str, Any] = {'key': name, 'path': path, 'bytes': _size(path)}
        try:
            doc = read_manifest(path)
            info = doc['info']
            item.update({'valid': doc['key'] == name, 'note': '',
                         'system': str(info.get('name', '')),
                         'method': str(info.get('method', '')),
                         'backend': str(doc.get('backend', '')),
                         'created': str(doc.get('created', '')),
                         'coordinates': len(info.get('coordinates', [])),
                         'optimisation': str(doc['compile']['optimisation'])})
        except (CacheError, OSError) as exc:
            item.update({'valid': False, 'note': str(exc)})
        out.append(item)
    return out


def clear(cache_dir: Optional[str] = None) -> int:
    """Remove every entry (and leftover temporary directory) of ours; return how many."""
    root = cache_dir or default_cache_dir()
    if not os.path.isdir(root) or os.path.islink(root):
        return 0
    removed = 0
    for name in os.listdir(root):
        path = os.path.join(root, name)
        if not (is_hex(name) or name.startswith(('.tmp-', '.trash-'))):
            continue
        try:
            st = os.lstat(path)
        except OSError:
            continue
        if st.st_uid != os.geteuid():
            continue
        if stat.S_ISDIR(st.st_mode) and not stat.S_ISLNK(st.st_mode):
            shutil.rmtree(path, ignore_errors=True)
        else:
            os.unlink(path)
        removed += is_hex(name)
    return removed


# -- command line ---------------------------------------------------------------------------
def cli_list(cache_dir: Optional[str] = None) -> int:
    """Print the entries of the cache (``serialdyn cache list``); return the exit code."""
    root = cache_dir or default_cache_dir()
    entries = list_entries(root)
    print(f'cache directory: {root} ({len(entries)} entries)')
    for item in entries:
        if item['valid']:
            print(f"{item['key'][:16]}  {item['system']:<24} {item['method']:<9} "
                  f"{item['backend']:<4} N={item['coordinates']:<3} {item['bytes']:>9} B  "
                  f"{item['optimisation']:<4} {item['created']}")
        else:
            print(f"{item['key'][:16]}  invalid: {item['note']}")
    return 0


def cli_clear(cache_dir: Optional[str] = None) -> int:
    """Remove the cache's entries (``serialdyn cache clear``); return the exit code."""
    root = cache_dir or default_cache_dir()
    print(f'removed {clear(root)} entries from {root}')
    return 0
