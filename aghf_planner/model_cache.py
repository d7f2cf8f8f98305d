"""The on-disk cache of derived models: generated numpy code, so a known system needs no sympy.

A derived model is code (the source text ``sympy.lambdify`` generates for each compiled
function), so it is trusted only from one folder that only this user can write:
``$AGHF_MODEL_CACHE`` if set, else ``$XDG_CACHE_HOME/aghf_planner`` or ``~/.cache/aghf_planner``.
The folder is created 0700; one that is not a real folder, is owned by someone else or is group-
or world-writable is not used (a warning, once), nor is a file in it that fails the same test.
``AGHF_MODEL_CACHE=off`` turns the cache off.

An entry is one JSON file named by a hash of its key and of the code version (the source of the
modules that derive, the sympy, numpy and Python versions), so a change of code never reads an
old entry. Files are written to a temporary name and renamed into place (``os.replace``), so a
reader sees a whole entry or none and two writers leave one valid entry; an unreadable, corrupt
or mismatching entry is a miss, and the caller derives and rewrites it.
"""

from __future__ import annotations

import builtins
import functools
import hashlib
import importlib
import importlib.util
import json
import logging
import os
import stat
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from types import CodeType, ModuleType
from typing import Any

log = logging.getLogger(__name__)

ENV = 'AGHF_MODEL_CACHE'
OFF = frozenset({'off', '0', 'no', 'false', 'none'})
MAX_ENTRY_BYTES = 32 << 20
"""An entry larger than this is neither written nor read (32 MiB)."""
MAX_ENTRIES = 2000
"""When the folder holds more entries than this, the oldest are removed (a node sees many
systems; the folder stays bounded)."""
FILENAME = '<aghf-model-cache>'
STALE_TEMPORARY_SECONDS = 3600.0
"""A temporary file this old is a dead writer's (a process killed while writing or compiling)."""

# Modules whose names the generated code may use; a name bound to anything else is not cached.
_REFERENCE_MODULES = ('numpy', 'math', 'functools', 'builtins')
# The modules whose source decides what a derivation produces.
_VERSIONED_MODULES = ('model', 'model_cache', 'systems', 'expressions', 'codegen', 'kernels')


class UncacheableError(ValueError):
    """A compiled function refers to a name the cache cannot rebind in a new process."""


def cache_dir() -> Path | None:
    """The cache folder, created if need be, or None when the cache is off or not safe to use."""
    setting = os.environ.get(ENV, '').strip()
    if setting.lower() in OFF or code_version() is None:
        return None
    if setting:
        path = Path(setting).expanduser()
    else:
        xdg = os.environ.get('XDG_CACHE_HOME', '')
        base = Path(xdg) if os.path.isabs(xdg) else Path.home() / '.cache'
        path = base / 'aghf_planner'
    if not path.is_absolute():
        _warn_once(f'model cache {path}: not an absolute path; the cache is off')
        return None
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = os.lstat(path)
    except OSError as exc:
        _warn_once(f'model cache {path}: {exc.strerror or exc}; the cache is off')
        return None
    problem = unsafe(info, stat.S_ISDIR)
    if problem:
        _warn_once(f'model cache {path}: {problem}; the cache is off')
        return None
    return path


def unsafe(info: os.stat_result, kind: Callable[[int], bool]) -> str:
    """Why a folder or file is not trusted ('' when it is): kind, owner, write permissions."""
    if not kind(info.st_mode):
        return 'not a regular folder or file (a link?)'
    if info.st_uid != os.geteuid():
        return f'owned by uid {info.st_uid}, not by this user ({os.geteuid()})'
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f'writable by group or others (mode {stat.S_IMODE(info.st_mode):o})'
    return ''


@functools.cache
def _warn_once(message: str) -> None:
    log.warning(message)


@functools.cache
def code_version() -> str | None:
    """A hash of everything a derived model depends on besides the system; None if the
    sources cannot be read (a zipped install: then there is no cache)."""
    digest = hashlib.sha256()
    digest.update(f'python {sys.version_info[0]}.{sys.version_info[1]}\n'.encode())
    here = Path(__file__).resolve().parent
    try:
        for name in _VERSIONED_MODULES:
            digest.update((here / f'{name}.py').read_bytes())
        digest.update(_package_version_text('sympy'))
        digest.update(_package_version_text('numpy'))
    except (OSError, ImportError) as exc:
        _warn_once(f'model cache: cannot tell the code version ({exc}); the cache is off')
        return None
    return digest.hexdigest()


def _package_version_text(name: str) -> bytes:
    """The version of a package; sympy's is read from its release.py, as importing it takes
    0.3 s (the same way in every process, so that every process computes the same hash)."""
    spec = importlib.util.find_spec(name)
    release = Path(spec.origin).parent / 'release.py' if spec and spec.origin else None
    if release is not None and release.is_file():
        return release.read_bytes()
    return f'{name} {importlib.import_module(name).__version__}\n'.encode()


def _entry_path(folder: Path, kind: str, key: str) -> Path:
    digest = hashlib.sha256(f'{code_version()}\n{kind}\n{key}'.encode()).hexdigest()
    return folder / f'{kind}-{digest[:40]}.json'


def _key_hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def load(kind: str, key: str) -> Any:
    """The data stored under (kind, key) by this code version, or None (a miss)."""
    folder = cache_dir()
    if folder is None:
        return None
    path = _entry_path(folder, kind, key)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:  # absent, or a symbolic link (ELOOP)
        return None
    with os.fdopen(fd, 'rb') as file:
        problem = unsafe(os.fstat(fd), stat.S_ISREG)
        if problem:
            _warn_once(f'model cache {path}: {problem}; not used')
            return None
        text = file.read(MAX_ENTRY_BYTES + 1)
    try:
        entry = json.loads(text) if len(text) <= MAX_ENTRY_BYTES else None
    except (ValueError, UnicodeDecodeError):
        entry = None
    if (not isinstance(entry, dict) or entry.get('version') != code_version()
            or entry.get('kind') != kind or entry.get('key') != _key_hash(key)):
        log.info('model cache %s: corrupt or stale, rebuilding it', path.name)
        return None
    return entry.get('data')


def store(kind: str, key: str, data: Any) -> bool:
    """Write ``data`` (JSON-able) under (kind, key), atomically; False if it was not written."""
    folder = cache_dir()
    if folder is None:
        return False
    import tempfile

    try:
        text = json.dumps({'version': code_version(), 'kind': kind, 'key': _key_hash(key),
                           'data': data}, separators=(',', ':'), allow_nan=False)
    except (TypeError, ValueError) as exc:  # not JSON-able (a NaN among numbers): not cached
        log.info('model cache: %s entry not written (%s)', kind, exc)
        return False
    if len(text) > MAX_ENTRY_BYTES:
        return False
    path = _entry_path(folder, kind, key)
    try:
        fd, temp = tempfile.mkstemp(prefix='.tmp-', suffix='.json', dir=folder)
    except OSError as exc:
        _warn_once(f'model cache {folder}: cannot write ({exc.strerror or exc})')
        return False
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as file:
            file.write(text)
        os.replace(temp, path)
    except OSError as exc:
        _warn_once(f'model cache {folder}: cannot write ({exc.strerror or exc})')
        try:
            os.unlink(temp)
        except OSError:
            pass
        return False
    _prune(folder)
    return True


def _prune(folder: Path) -> None:
    """Remove the oldest entries (and compiled kernels) beyond :data:`MAX_ENTRIES`, and the
    temporary files of writers that died before renaming them (older than an hour)."""
    try:
        with os.scandir(folder) as listing:
            files = [(e.name, e.stat(follow_symlinks=False).st_mtime, e.path) for e in listing
                     if e.name.endswith(('.json', '.so')) and e.is_file(follow_symlinks=False)]
    except OSError:
        return
    stale = time.time() - STALE_TEMPORARY_SECONDS
    entries = [(mtime, path) for name, mtime, path in files if not name.startswith('.tmp-')]
    doomed = [path for name, mtime, path in files if name.startswith('.tmp-') and mtime < stale]
    if len(entries) > MAX_ENTRIES:
        entries.sort()
        doomed += [path for _, path in entries[:len(entries) - MAX_ENTRIES]]
    for path in doomed:
        try:
            os.unlink(path)
        except OSError:
            pass


# --- compiled functions as data ------------------------------------------------------------
@functools.cache
def _references() -> dict[int, str]:
    """id(object) -> 'module:attribute' for every public attribute of the reference modules."""
    refs: dict[int, str] = {}
    for name in reversed(_REFERENCE_MODULES):  # the first module's spelling wins
        module = importlib.import_module(name)
        refs[id(module)] = name
        for attr, value in vars(module).items():
            if not attr.startswith('_'):
                refs[id(value)] = f'{name}:{attr}'
    return refs


def _global_names(code: CodeType) -> Iterable[str]:
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, CodeType):
            yield from _global_names(const)


def function_record(fn: Callable) -> dict[str, Any]:
    """A function generated by ``sympy.lambdify`` as data: its source and the names it uses.

    Raises :class:`UncacheableError` if the source is not known or a name is bound to an object
    outside numpy, math, functools and builtins.
    """
    import linecache

    code = fn.__code__
    source = ''.join(linecache.getlines(code.co_filename))
    if not source:
        raise UncacheableError(f'no source for {fn.__name__}')
    refs = _references()
    bindings = {}
    for name in set(_global_names(code)):
        if name not in fn.__globals__:
            continue  # an attribute name, or a builtin
        ref = refs.get(id(fn.__globals__[name]))
        if ref is None:
            raise UncacheableError(f'{fn.__name__} uses {name!r}, which cannot be rebound')
        bindings[name] = ref
    return {'name': fn.__name__, 'source': source, 'globals': dict(sorted(bindings.items()))}


def restore_function(record: Any) -> Callable:
    """The function of a :func:`function_record`; ValueError if the record is malformed."""
    try:
        name, source, bindings = record['name'], record['source'], record['globals']
        namespace: dict[str, Any] = {'__builtins__': builtins}
        for attr, ref in bindings.items():
            namespace[attr] = _resolve(ref)
        exec(compile(source, FILENAME, 'exec'), namespace)  # noqa: S102 - our own cached code
        fn = namespace[name]
    except Exception as exc:  # damaged code can raise anything: a damaged entry is a miss
        raise ValueError(f'malformed cached function ({type(exc).__name__}: {exc})') from None
    if not callable(fn):
        raise ValueError('malformed cached function (not callable)')
    return fn


def _resolve(ref: str) -> Any:
    module_name, _, attr = ref.partition(':')
    if module_name not in _REFERENCE_MODULES:
        raise ValueError(f'module {module_name!r} is not one the cache binds')
    module: ModuleType = importlib.import_module(module_name)
    return getattr(module, attr) if attr else module


__all__ = ['ENV', 'UncacheableError', 'cache_dir', 'code_version', 'function_record', 'load',
           'restore_function', 'store', 'unsafe']
