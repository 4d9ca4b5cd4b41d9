"""One generic registry (lm-eval's ``Registry[T]`` idea): lazy ``"module:attr"`` targets, a base-class check,
third-party entries from a Python entry-point group, and "did you mean" errors.

Built-in targets are strings, so listing names never imports a heavy model module; a target is imported the
first time ``get`` asks for it. A third-party package registers in its own ``pyproject.toml``::

    [project.entry-points."harness.adapters"]
    my-model = "my_package.adapter:MyModelAdapter"

and ``harness run --models my-model`` finds it with no change to the harness.
"""

from __future__ import annotations

import importlib
from importlib import metadata
from typing import Generic, TypeVar

from harness.errors import HarnessError, did_you_mean

T = TypeVar("T")


class RegistryError(HarnessError):
    """A registered target cannot be imported or is not the kind of object the registry holds."""


class Registry(Generic[T]):
    """Name -> class. ``kind`` names the entries in messages ("world model", "environment")."""

    def __init__(self, kind: str, base_cls: type, entry_point_group: str | None = None,
                 builtins: dict[str, str] | None = None) -> None:
        self.kind = kind
        self.base_cls = base_cls
        self.entry_point_group = entry_point_group
        self._targets: dict[str, str | type] = dict(builtins or {})
        self._origin: dict[str, str] = {name: "built-in" for name in self._targets}
        self._loaded: dict[str, type] = {}
        self._entry_points_read = False

    # ---- registration ----------------------------------------------------------------------------------
    def register(self, name: str, target: str | type | None = None):
        """Register ``target`` (a class or ``"module:attr"``) under ``name``; usable as a class decorator."""
        if target is None:
            def deco(cls):
                self.register(name, cls)
                return cls
            return deco
        if name in self._targets and self._targets[name] != target:
            raise RegistryError(f"{self.kind} {name!r} is already registered ({self._origin[name]}: "
                                f"{self._describe(self._targets[name])})")
        self._targets[name] = target
        self._origin.setdefault(name, "register()")
        self._loaded.pop(name, None)
        return target

    def unregister(self, name: str) -> None:
        self._targets.pop(name, None)
        self._origin.pop(name, None)
        self._loaded.pop(name, None)

    def _read_entry_points(self) -> None:
        if self._entry_points_read or not self.entry_point_group:
            return
        self._entry_points_read = True
        for ep in metadata.entry_points(group=self.entry_point_group):
            if ep.name in self._targets:  # a built-in wins; a clash is reported, not silently swapped
                if self._targets[ep.name] != ep.value:
                    self._origin[ep.name] += f" (entry point {ep.value!r} from {ep.dist.name if ep.dist else '?'} " \
                                             "ignored: name taken)"
                continue
            self._targets[ep.name] = ep.value
            self._origin[ep.name] = f"entry point of {ep.dist.name if ep.dist else 'an installed package'}"

    def refresh(self) -> None:
        """Read the entry-point group again (after installing a package in this process)."""
        self._entry_points_read = False
        importlib.invalidate_caches()

    # ---- lookup ----------------------------------------------------------------------------------------
    def names(self) -> list[str]:
        self._read_entry_points()
        return list(self._targets)

    def __contains__(self, name: str) -> bool:
        return name in self.names()

    def __iter__(self):
        return iter(self.names())

    def origin(self, name: str) -> str:
        self._read_entry_points()
        return self._origin.get(name, "?")

    def get(self, name: str) -> type[T]:
        self._read_entry_points()
        if name in self._loaded:
            return self._loaded[name]
        if name not in self._targets:
            raise did_you_mean(name, self._targets, self.kind)
        target = self._targets[name]
        cls = self._import(name, target) if isinstance(target, str) else target
        if not (isinstance(cls, type) and issubclass(cls, self.base_cls)):
            raise RegistryError(f"{self.kind} {name!r} ({self._describe(target)}) is {cls!r}, "
                                f"not a subclass of {self.base_cls.__module__}.{self.base_cls.__name__}")
        declared = getattr(cls, "name", name)
        if declared != name:
            raise RegistryError(f"{self.kind} {name!r} ({self._describe(target)}) declares name {declared!r}; "
                                "the registry key and the class's `name` must agree")
        self._loaded[name] = cls
        return cls

    def _import(self, name: str, target: str):
        return import_target(target, f"{self.kind} {name!r} ({self._origin.get(name, '?')})")

    @staticmethod
    def _describe(target) -> str:
        return target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"


def import_target(target: str, what: str):
    """The object a ``"module:attr"`` string names (``attr`` may be dotted); ``what`` names its owner in errors."""
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise RegistryError(f"{what}: target {target!r} is not of the form 'module:attr'")
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise RegistryError(f"{what}: cannot import {module!r}: {e}") from e
    try:
        obj = mod
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise RegistryError(f"{what}: module {module!r} has no attribute {attr!r}") from None
    return obj
