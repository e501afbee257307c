"""The command line's one lazy import: a module named by a string, imported when it is used.

``magcal --help``, ``magcal config`` and ``magcal vehicle-sync`` must answer without loading the
store (DuckDB, pyarrow, scipy: ~1.5 s), Prefect (~2 s) or matplotlib, so nothing heavy is
imported at the top of :mod:`services.cli` or :mod:`services.cli.parser`. Instead the parser
names each command's function as ``"module:function"`` and :func:`load` imports that module
only when the command runs; every command module then imports what it needs at its top. The
flow commands load their Prefect flows the same way, after their preconditions
(:func:`services.cli.prefect_setup.load_flows`), so that a refusal answers before Prefect loads.

Nowhere else in the command line is an import deferred: no import inside a function.

May import: the standard library only.
"""

from __future__ import annotations

import gc
import importlib
from contextlib import contextmanager


@contextmanager
def imports_without_gc():
    """Around heavy imports (storage, the numerics, Prefect, the flows): the cyclic garbage
    collector off, then what the imports made frozen (``gc.freeze``) and the collector on again.
    Importing them leaves ~160 000 container objects the collector tracks and only a few thousand
    garbage cycles (~430 collections, ~7 000 objects freed); with the collector on it scans the
    survivors again and again while importing, during the flow and once more at exit (together
    ~0.5-0.8 s CPU of a ``magcal calibrate``, measured with ``bench/bench_up.py``). Frozen objects
    stay alive, as imported modules do anyway. A collector the caller turned off stays off."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.freeze()
            gc.enable()


def load(name: str):
    """The module ``name`` (``"pipelines.demo"``) or one of its attributes (``"module:function"``),
    imported now (:func:`imports_without_gc`)."""
    module_name, _, attribute = name.partition(":")
    with imports_without_gc():
        module = importlib.import_module(module_name)
    return getattr(module, attribute) if attribute else module


__all__ = ["load", "imports_without_gc"]
