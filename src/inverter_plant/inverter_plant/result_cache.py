"""A folder of results kept under content hashes: computed once, read by the next run.

Shared by the run reports' cache (:mod:`scenario_runner.report_cache`) and the controllers'
design cache (:mod:`hinf_controller.design_cache`). Each entry is one pickle file named by a
key that hashes everything the result depends on (:func:`content_key`: the given content and
the source of the packages that compute it, with the versions of python-control, numpy,
scipy, matplotlib and slycot), so a changed input or a changed computation never reads an
older result.

The folder is :data:`CACHE_ENV`'s, else ``$XDG_CACHE_HOME/inverter_hinf/report`` (``~/.cache``
without it); ``CACHE_ENV=none`` keeps nothing. Entries are written to a temporary file and
renamed (never half-written).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import pickle
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: The environment variable naming the cache folder (``none``: no cache).
CACHE_ENV = "INVERTER_REPORT_CACHE"

#: The packages whose source every key hashes unless told otherwise.
ALL_PACKAGES = ("hinf_controller", "inverter_plant", "scenario_runner")

#: The libraries whose versions every key hashes.
LIBRARIES = ("control", "numpy", "scipy", "matplotlib", "slycot")


def cache_dir() -> Path | None:
    """The cache folder (see the module docstring); None when :data:`CACHE_ENV` is ``none``.

    Examples
    --------
    >>> import os
    >>> os.environ[CACHE_ENV] = "none"
    >>> cache_dir() is None
    True
    >>> del os.environ[CACHE_ENV]
    """
    value = os.environ.get(CACHE_ENV, "")
    if value.lower() == "none":
        return None
    if value:
        return Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "inverter_hinf" / "report"


def library_version(name: str) -> str:
    """The installed version of the distribution `name` (found, not imported).

    Read from the name of its ``<name>-<version>.dist-info`` folder beside the package, where
    there is one: ``importlib.metadata`` takes 0.05 s to import and 0.04 s to look five
    versions up (measured), in each process that makes a cache key (the command's, the
    scenario's, the controller's, the report's children). Elsewhere importlib.metadata says.

    Examples
    --------
    >>> from importlib.metadata import version
    >>> library_version("numpy") == version("numpy")
    True
    """
    spec = importlib.util.find_spec(name)
    if spec is not None and spec.origin:
        folder = Path(spec.origin).parent.parent
        found = [
            entry[len(name) + 1 : -len(".dist-info")]
            for entry in os.listdir(folder)
            if entry.startswith(f"{name}-") and entry.endswith(".dist-info")
        ]
        if len(found) == 1:
            return found[0]
    from importlib.metadata import version

    return version(name)


@functools.cache
def source_digest(packages: Sequence[str] = ALL_PACKAGES) -> bytes:
    """SHA-256 of the library versions and the source of `packages` (found, not imported)."""
    digest = hashlib.sha256()
    for name in LIBRARIES:
        digest.update(f"{name} {library_version(name)}\0".encode())
    for package in packages:
        folder = Path(importlib.util.find_spec(package).origin).parent
        for path in sorted(folder.rglob("*.py")):
            digest.update(str(path.relative_to(folder)).encode() + b"\0" + path.read_bytes())
    return digest.digest()


def content_key(
    kind: str, content: dict[str, Any], arrays=(), packages: Sequence[str] = ALL_PACKAGES
) -> str:
    """The key of a cached result: SHA-256 of `kind`, `content` (JSON), the `arrays`'
    shapes and float64 bytes, and the source of `packages` (see :func:`source_digest`).

    Examples
    --------
    >>> content_key("x", {"a": 1}) == content_key("x", {"a": 1}) != content_key("x", {"a": 2})
    True
    """
    import numpy as np

    digest = hashlib.sha256(source_digest(tuple(packages)))
    digest.update(json.dumps({kind: content}, sort_keys=True, default=str).encode())
    for array in arrays:
        values = np.ascontiguousarray(array, dtype=float)
        digest.update(repr(values.shape).encode() + values.tobytes())
    return digest.hexdigest()


def entry_path(folder: Path | str, key: str) -> Path:
    """The file of the entry `key` in `folder`."""
    return Path(folder) / f"{key}.pickle"


def load(folder: Path | str | None, key: str) -> tuple[Any | None, str | None]:
    """``(result, problem)``: the result kept under `key` or None, and why an entry that is
    there could not be read (None when there is no folder or no entry)."""
    if folder is None:
        return None, None
    path = entry_path(folder, key)
    try:
        with open(path, "rb") as stream:
            return pickle.load(stream), None
    except FileNotFoundError:
        return None, None
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
        return None, f"{path} is unreadable ({type(exc).__name__}: {exc})"
    except (ValueError, TypeError, IndexError, KeyError) as exc:  # bytes that unpickle wrong
        return None, f"{path} is unreadable ({type(exc).__name__}: {exc})"


def read(folder: Path | str | None, key: str) -> Any | None:
    """The result kept under `key`, or None (no folder, no entry, an unreadable one)."""
    return load(folder, key)[0]  # an unreadable entry is computed again


def write(folder: Path | str | None, key: str, result: Any) -> None:
    """Keep a result under `key` (nothing without a folder, or when the disk refuses)."""
    if folder is None:
        return
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as stream:
                pickle.dump(result, stream)
            os.replace(temporary, entry_path(folder, key))
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
    except OSError:  # a read-only or full disk: the caller does without the cache
        pass
