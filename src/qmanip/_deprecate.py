"""Deprecation shims of one release: an old spelling keeps working and warns once per process.

Every shim here names the release that removes it (:data:`REMOVED_IN`) and what to write instead.
"""

from __future__ import annotations

import functools
import warnings

__all__ = ["REMOVED_IN", "warn_once", "keyword_only", "renamed", "old_names"]

#: The release that drops every shim of this module.
REMOVED_IN = "0.3"

_WARNED: set[str] = set()


def warn_once(key: str, message: str, stacklevel: int = 3) -> None:
    """A :class:`DeprecationWarning` with ``message``, the first time ``key`` is met in this process.
    It points at the caller of the deprecated name (``stacklevel`` frames up), past the wrappers
    of this module."""
    import sys

    if key in _WARNED:
        return
    _WARNED.add(key)
    frame, level = sys._getframe(stacklevel - 1), stacklevel
    while frame is not None and frame.f_code.co_filename == __file__:
        frame, level = frame.f_back, level + 1
    warnings.warn(f"{message} (deprecated; removed in qmanip {REMOVED_IN})", DeprecationWarning, stacklevel=level)


def keyword_only(positional: int, old_order: tuple[str, ...]):
    """Wrap a function whose parameters after the first ``positional`` became keyword-only: a call
    that still passes more positionally maps them onto ``old_order`` (the parameters' old order),
    with a deprecation warning once. A parameter given both ways is a ``TypeError``, as Python's."""

    def wrap(func):
        @functools.wraps(func)
        def call(*args, **kwargs):
            if len(args) > positional:
                extra = args[positional:]
                if len(extra) > len(old_order):
                    raise TypeError(f"{func.__name__}() takes at most {positional + len(old_order)} positional "
                                    f"arguments ({len(args)} given)")
                names = old_order[:len(extra)]
                for name, value in zip(names, extra):
                    if name in kwargs:
                        raise TypeError(f"{func.__name__}() got multiple values for argument {name!r}")
                    kwargs[name] = value
                warn_once(f"{func.__module__}.{func.__qualname__}:positional",
                          f"{func.__name__}(): pass {', '.join(names)} by keyword ({names[0]}=...)")
                args = args[:positional]
            return func(*args, **kwargs)
        return call
    return wrap


def renamed(**old_to_new: str):
    """Wrap a function whose keyword arguments were renamed (``old="new"``): a call that still uses
    an old name passes its value on under the new one, with a deprecation warning once."""

    def wrap(func):
        @functools.wraps(func)
        def call(*args, **kwargs):
            for old, new in old_to_new.items():
                if old in kwargs:
                    if new in kwargs:
                        raise TypeError(f"{func.__name__}() got both {old!r} and its new name {new!r}")
                    kwargs[new] = kwargs.pop(old)
                    warn_once(f"{func.__module__}.{func.__qualname__}:{old}",
                              f"{func.__name__}(): the keyword {old}= is now {new}=")
            return func(*args, **kwargs)
        return call
    return wrap


def old_names(module: str, names: dict):
    """A module's ``__getattr__`` that serves the names of 0.1 in ``names`` (old name -> the object
    now called otherwise), each with a deprecation warning once."""

    def __getattr__(name: str):
        if name in names:
            new = names[name]
            warn_once(f"{module}.{name}", f"{module}.{name} is now {getattr(new, '__name__', new)}")
            return new
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    return __getattr__
