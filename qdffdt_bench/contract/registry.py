"""Name → factory tables, filled by plugins discovered through entry points.

Plugins are Python entry points in the group ``qdffdt_bench.plugins``; each names a
``register(registry)`` function (a function, not a module, so that loading is explicit).
:func:`load_plugins` runs them; nothing here runs on ``import qdffdt_bench``.

Rules (docs/design.md §5):
- a plugin registers suites only under its own entry-point name (``toy`` or ``toy/...``), its
  command group (a Typer app, mounted as ``qdffdt-bench <plugin> ...``) only as ``<plugin>``, and
  other components only as ``<plugin>/<name>``; built-ins (``vector``, ``nature_cnn``, ...) are
  registered by the core itself;
- a duplicate name, a failing import or a failing ``register`` raises :class:`PluginError`
  naming the plugin and its entry point;
- factories may be given as ``"module:attr"`` strings so heavy imports happen on first use.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata as md
import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from ..util.errors import PluginError, UnknownNameError

if TYPE_CHECKING:
    from ..data.normalizers import Normalizer
    from .suite import Suite

GROUP = "qdffdt_bench.plugins"
DISABLE_ENV = "QDFFDT_BENCH_DISABLE_PLUGIN_AUTOLOAD"
T = TypeVar("T")


def resolve(obj: Any) -> Any:
    """Import ``"module:attr"`` strings; pass anything else through."""
    if isinstance(obj, str):
        mod, _, attr = obj.partition(":")
        target = importlib.import_module(mod)
        for part in attr.split("."):
            target = getattr(target, part)
        return target
    return obj


class Table(Generic[T]):
    """One kind of registered component (suites, encoders, normalizers)."""

    def __init__(self, registry: Registry, kind: str):
        self._registry = registry
        self.kind = kind
        self._items: dict[str, Any] = {}
        self.owner: dict[str, str] = {}

    def add(self, name: str, factory: T | str) -> None:
        owner = self._registry.current_plugin or "builtin"
        if owner != "builtin":
            exact = self.kind in ("suite", "command")  # may take the plugin's own name
            nested = self.kind != "command"  # may take '<plugin>/...'
            allowed = (exact and name == owner) or (nested and name.startswith(owner + "/"))
            if not allowed:
                form = " or ".join(f for f, ok in ((f"'{owner}'", exact), (f"'{owner}/...'", nested)) if ok)
                raise PluginError(f"plugin '{owner}' may only register {self.kind}s named {form}, not '{name}'")
        if name in self._items:
            raise PluginError(
                f"duplicate {self.kind} '{name}': registered by '{self.owner[name]}' and again by '{owner}'"
            )
        self._items[name] = factory
        self.owner[name] = owner

    def get(self, name: str) -> T:
        if name not in self._items:
            raise UnknownNameError(self.kind, name, self._items)
        item = self._items[name]
        if isinstance(item, str):
            try:
                item = resolve(item)
            except Exception as exc:  # noqa: BLE001 - re-raised with the owner named
                raise PluginError(
                    f"{self.kind} '{name}' of plugin '{self.owner[name]}': cannot import '{item}': {exc}"
                ) from exc
            self._items[name] = item
        return item

    def names(self) -> list[str]:
        return sorted(self._items)

    def registered(self, name: str) -> Any:
        """What was registered under ``name`` as it was given: a factory, or its ``"module:attr"`` string not
        yet imported."""
        return self._items[name]

    def __contains__(self, name: str) -> bool:
        return name in self._items


class Registry:
    """An instance-scoped registry: tests build fresh ones; the CLI uses :func:`default_registry`."""

    def __init__(self, builtins: bool = True):
        self.current_plugin: str | None = None
        self.plugins: dict[str, str] = {}  # plugin name -> entry point value
        self.suites: Table[Callable[[], Suite]] = Table(self, "suite")
        self.encoders: Table[Callable[..., Any]] = Table(self, "encoder")
        self.normalizers: Table[Callable[[], Normalizer]] = Table(self, "normalizer")
        self.commands: Table[Any] = Table(self, "command")  # plugin name -> typer.Typer
        self._suite_cache: dict[str, Suite] = {}
        self.broken: dict[str, str] = {}  # plugin name -> why it failed to load (load_plugins(skip_broken=True))
        self._requires: dict[str, tuple[tuple[str, ...], str]] = {}  # plugin -> (modules, how to install them)
        if builtins:
            self.encoders.add("vector", "qdffdt_bench.nn.encoders:VectorEncoder")
            self.encoders.add("nature_cnn", "qdffdt_bench.nn.encoders:NatureCNN")
            self.normalizers.add("standard", "qdffdt_bench.data.normalizers:StandardNormalizer")
            self.normalizers.add("identity", "qdffdt_bench.data.normalizers:IdentityNormalizer")
            self.normalizers.add("image255", "qdffdt_bench.data.normalizers:ImageNormalizer")

    @contextlib.contextmanager
    def plugin_scope(self, name: str) -> Iterator[None]:
        prev, self.current_plugin = self.current_plugin, name
        try:
            yield
        finally:
            self.current_plugin = prev

    def register_plugin(self, name: str, register: Callable[[Registry], object], source: str = "") -> None:
        """Run one plugin's ``register`` function inside its namespace (what it returns is ignored)."""
        if name in self.plugins:
            raise PluginError(f"duplicate plugin '{name}': {self.plugins[name]} and {source}")
        self.plugins[name] = source or repr(register)
        with self.plugin_scope(name):
            try:
                register(self)
            except PluginError:
                raise
            except (Exception, SystemExit) as exc:  # noqa: BLE001 - a plugin calling sys.exit() must not end the CLI
                raise PluginError(f"plugin '{name}' ({source}) failed in register(): {exc!r}") from exc

    def requires(self, modules: tuple[str, ...], install: str) -> None:
        """Declare, inside a plugin's ``register``, the modules its suites and commands import (a simulator
        installed by an extra: ``("mujoco",)``, ``"pip install 'qdffdt-bench[mujoco]'"``). The plugin still
        registers without them; using one of its suites says in one line what is missing and how to install it."""
        if self.current_plugin is None:
            raise PluginError("registry.requires() is for a plugin's register(registry)")
        self._requires[self.current_plugin] = (tuple(modules), install)

    def missing(self, plugin: str) -> str | None:
        """Why ``plugin``'s suites cannot run here (its declared modules that are not installed), or None."""
        modules, install = self._requires.get(plugin, ((), ""))
        absent = [m for m in modules if not _installed(m)]
        if not absent:
            return None
        return f"plugin '{plugin}' needs {', '.join(absent)}, not installed here: {install}"

    def suite(self, name: str, require: bool = True) -> Suite:
        """The suite object for ``name`` (built once, then cached). ``require``: refuse, in one line, a suite whose
        plugin's declared modules are missing; False builds it anyway if its module imports (what only reads its
        spec and names, e.g. ``report``'s layouts, needs no simulator)."""
        plugin = name.split("/")[0]
        if name not in self.suites and plugin in self.broken:
            raise PluginError(self.broken[plugin])
        if require and name in self.suites and (why := self.missing(self.suites.owner[name])):
            raise PluginError(why)
        if name not in self._suite_cache:
            factory = self.suites.get(name)
            try:
                self._suite_cache[name] = factory()
            except ImportError as exc:  # a module its constructor imports is missing (require=False)
                raise PluginError(f"suite '{name}' of plugin '{self.suites.owner[name]}' cannot be built: "
                                  f"{exc}") from exc
        return self._suite_cache[name]


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # an import hook that refuses it, or a broken half-installed package
        return False


def load_plugins(registry: Registry, entry_points: list[md.EntryPoint] | None = None,
                 skip_broken: bool = False) -> Registry:
    """Discover and run every ``qdffdt_bench.plugins`` entry point. ``skip_broken``: a plugin that fails to
    load is left out (its error kept in ``registry.broken``, and raised when one of its names is asked for)
    instead of failing the whole registry."""
    eps = list(md.entry_points(group=GROUP)) if entry_points is None else entry_points
    for ep in sorted(eps, key=lambda e: e.name):
        try:
            _load_one(registry, ep)
        except PluginError as exc:
            if not skip_broken:
                raise
            registry.broken[ep.name] = str(exc)
        except KeyboardInterrupt:  # Ctrl-C on a plugin that hangs, or one that raises it: which one, in one line
            raise KeyboardInterrupt(f"while loading plugin '{ep.name}' ({ep.value}): its import or register() did "
                                    f"not return; {DISABLE_ENV}=1 runs without plugins, or uninstall it") from None
    return registry


def _load_one(registry: Registry, ep: md.EntryPoint) -> None:
    """Import one entry point's ``register`` and run it; any failure is a :class:`PluginError` naming it."""
    try:
        fn = ep.load()
    except (Exception, SystemExit) as exc:  # noqa: BLE001
        raise PluginError(f"plugin '{ep.name}' ({ep.value}) failed to import: {exc!r}") from exc
    if not callable(fn):
        raise PluginError(f"plugin '{ep.name}' ({ep.value}) must name a register(registry) function")
    registry.register_plugin(ep.name, fn, ep.value)


def quiet_third_party() -> None:
    """Silence what third-party packages print that a user of the harness cannot act on (our own warnings
    stay): gymnasium-robotics' notice about AdroitHand v1 rewards, printed whenever it is imported."""
    import warnings

    try:
        from farama_notifications import notifications

        notifications.pop("gymnasium_robotics", None)
    except ImportError:
        pass
    warnings.filterwarnings("ignore", module=r"gymnasium_robotics(\.|$)")


_DEFAULT: Registry | None = None


def default_registry() -> Registry:
    """The process-wide registry with every installed plugin loaded (once)."""
    global _DEFAULT
    if _DEFAULT is None:
        reg = Registry()
        quiet_third_party()  # the in-tree plugins import gymnasium-robotics
        if os.environ.get(DISABLE_ENV, "") not in ("1", "true", "yes"):
            # one broken third-party plugin must not take every other suite down: skip it, say so once
            load_plugins(reg, skip_broken=True)
            for msg in reg.broken.values():
                print(f"warning: {msg}; its suites are unavailable", file=sys.stderr)
        _DEFAULT = reg
    return _DEFAULT
