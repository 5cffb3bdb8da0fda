"""A researcher's own methods and specs, in a module of their own, on every backend.

A *plugin* is a Python module that, when imported, registers learners
(:func:`qmanip.learning.methods.register`) and specs (:func:`qmanip.experiments.register_spec`).
Name it on the command line (``qmanip reproduce --plugins mymodule`` or ``--plugins
path/to/mine.py``; ``learn``, ``methods`` and ``report`` take the option too) or in the
``qmanip.plugins`` entry-point group of an installed package::

    [project.entry-points."qmanip.plugins"]
    mine = "mypackage.qmanip_plugin"          # a module: importing it registers
    other = "mypackage.plugin:register"       # or a function, called once with no arguments

Entry points load by themselves; ``--plugins`` names the rest. The driver resolves each plugin
to a :class:`Plugin` (its module name, and the file it was found in) and hands those to every
worker, which loads them before its first unit: by name where the module is importable there
(a Ray cluster's nodes), from the driver's file otherwise (loky's and a local Ray's workers,
which need not share the driver's ``sys.path``).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import NamedTuple

__all__ = ["Plugin", "ENTRY_POINT_GROUP", "resolve", "load", "entry_points"]

#: The entry-point group whose entries qmanip loads at the start of learn, methods, reproduce
#: and report.
ENTRY_POINT_GROUP = "qmanip.plugins"


class Plugin(NamedTuple):
    """A plugin as the workers receive it: ``module`` (the import name), ``path`` (the file the
    driver loaded it from, or None) and ``call`` (a function of the module to call once, or "")."""

    module: str
    path: str | None = None
    call: str = ""


_LOADED: dict[Plugin, object] = {}


def _import(p: Plugin):
    """Import ``p``'s module: from ``sys.modules``, by name, or from its file."""
    if p.module in sys.modules:
        return sys.modules[p.module]
    try:
        return importlib.import_module(p.module)
    except ModuleNotFoundError as exc:
        if p.path is None or exc.name != p.module.split(".")[0] and exc.name != p.module:
            raise
    spec = importlib.util.spec_from_file_location(p.module, p.path)
    if spec is None or spec.loader is None:
        raise ImportError(f"plugin {p.module!r}: cannot load {p.path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[p.module] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[p.module]
        raise
    return mod


def _activate(p: Plugin) -> Plugin:
    """Load ``p`` once per process; returns it with the file it came from."""
    key = p._replace(path=None)
    if key in _LOADED:
        return _LOADED[key]
    mod = _import(p)
    if p.call:
        getattr(mod, p.call)()
    done = p._replace(path=p.path or getattr(mod, "__file__", None))
    _LOADED[key] = done
    return done


def resolve(name: str) -> Plugin:
    """The :class:`Plugin` of a ``--plugins`` entry: a module name (``pkg.mod``, optionally
    ``pkg.mod:function``) or the path of a ``.py`` file (its stem is the module's name)."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"--plugins: expected a module name or a .py file, got {name!r}")
    name = name.strip()
    if name.endswith(".py") or "/" in name or "\\" in name:
        path = Path(name).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"--plugins: {name}: no such file")
        return Plugin(path.stem, str(path))
    module, _, call = name.partition(":")
    return Plugin(module, None, call)


def entry_points() -> list[Plugin]:
    """The installed ``qmanip.plugins`` entry points, as plugins."""
    from importlib.metadata import entry_points as eps

    out = []
    for ep in eps(group=ENTRY_POINT_GROUP):
        module, _, call = ep.value.partition(":")
        out.append(Plugin(module.strip(), None, call.strip()))
    return out


def load(plugins=(), *, with_entry_points: bool = True) -> tuple[Plugin, ...]:
    """Load ``plugins`` (names as :func:`resolve` reads them, or :class:`Plugin` records) and,
    with ``with_entry_points``, every installed entry point, each once per process. Returns the
    loaded plugins with their files, which is what a worker needs to load them too. An import
    error names the plugin."""
    todo = (entry_points() if with_entry_points else []) + [p if isinstance(p, Plugin) else resolve(p) for p in plugins]
    out = []
    for p in todo:
        try:
            out.append(_activate(p))
        except Exception as exc:
            raise ValueError(f"--plugins: {p.module}{':' + p.call if p.call else ''}: "
                             f"{type(exc).__name__}: {exc}") from exc
    return tuple(dict.fromkeys(out))
