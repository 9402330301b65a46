"""The run reports' cache: results that depend only on the experiment and its design.

A report computes, beside its run, things its samples do not change: the robustness analysis
(:mod:`scenario_runner.report_robustness`) and the design's figures and THD repeats
(:func:`scenario_runner.report.prepare_report`). They are kept here, each under a key that
hashes everything they depend on (:func:`content_key`: the given content and the source of
the packages that compute them, with the versions of python-control, numpy, scipy and
matplotlib), so a second run of the same experiment reads them instead of computing them
again; its report says so.

The folder is :data:`CACHE_ENV`'s, else ``$XDG_CACHE_HOME/inverter_hinf/report`` (``~/.cache``
without it); ``CACHE_ENV=none`` keeps nothing (every report computes everything). Each entry
is one pickle file, written to a temporary file and renamed (never half-written).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

#: The environment variable naming the cache folder (``none``: no cache).
CACHE_ENV = "INVERTER_REPORT_CACHE"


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


@functools.cache
def _source_digest() -> bytes:
    """SHA-256 of the library versions and the source of the three packages: a changed
    computation never reads an older result."""
    from importlib.metadata import version

    import hinf_controller
    import inverter_plant
    import scenario_runner

    digest = hashlib.sha256()
    for name in ("control", "numpy", "scipy", "matplotlib", "slycot"):
        digest.update(f"{name} {version(name)}\0".encode())
    for package in (hinf_controller, inverter_plant, scenario_runner):
        folder = Path(package.__file__).parent
        for path in sorted(folder.rglob("*.py")):
            digest.update(str(path.relative_to(folder)).encode() + b"\0" + path.read_bytes())
    return digest.digest()


def content_key(kind: str, content: dict[str, Any], arrays=()) -> str:
    """The key of a cached result: SHA-256 of `kind`, `content` (JSON), the `arrays`'
    shapes and float64 bytes, and the source (see the module docstring)."""
    import numpy as np

    digest = hashlib.sha256(_source_digest())
    digest.update(json.dumps({kind: content}, sort_keys=True, default=str).encode())
    for array in arrays:
        values = np.ascontiguousarray(array, dtype=float)
        digest.update(repr(values.shape).encode() + values.tobytes())
    return digest.hexdigest()


def read(folder: Path | str | None, key: str) -> Any | None:
    """The result kept under `key`, or None (no folder, no entry, an unreadable one)."""
    if folder is None:
        return None
    try:
        with open(Path(folder) / f"{key}.pickle", "rb") as stream:
            return pickle.load(stream)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError):
        return None  # computed again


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
            os.replace(temporary, folder / f"{key}.pickle")
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
    except OSError:  # a read-only or full disk: the report does without the cache
        pass
