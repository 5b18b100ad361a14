"""The component registry and the plugin manager.

The core owns a table ``(stage, name) -> Component``. Plugins fill it through the
``dmap_register_components`` hook; both dmap's built-in plugins and third-party packages are found
through the ``dmap`` entry-point group, and only there (the core names no plugin module). A
third-party entry point that fails to load produces a warning naming its distribution, never an
exception. Set ``DMAP_DISABLE_PLUGIN_AUTOLOAD=1`` to load only the entry points of the ``dmap``
distribution itself (for tests, or to debug a broken install). :meth:`ComponentRegistry.create`
checks what a factory returns against its stage's protocol, so a plugin whose method is missing or
takes other arguments (every stage method takes the run context ``ctx`` last), or that still
defines the per-input ``begin`` hook the pipeline no longer calls, fails when it is built, naming
the plugin and the method, not mid-run.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import warnings
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Iterable, Iterator

import pluggy

from dmap import hookspecs
from dmap.errors import ConfigError, PluginError, UnknownComponentError
from dmap.interfaces import STAGE_PROTOCOLS

ENTRY_POINT_GROUP = hookspecs.PROJECT
"""Entry-point group in which built-in and third-party plugins are declared."""
DIST_NAME = hookspecs.PROJECT
"""Distribution whose entry points are dmap's own plugins (loaded even with autoload off)."""
AUTOLOAD_ENV = f"{hookspecs.PROJECT.upper()}_DISABLE_PLUGIN_AUTOLOAD"
"""Environment variable that, set to anything but ``""`` or ``"0"``, turns third-party autoload off."""
STAGES: tuple[str, ...] = tuple(STAGE_PROTOCOLS)


@dataclass(frozen=True)
class Component:
    """One registered implementation of a stage.

    Attributes:
        stage: stage name (a key of :data:`dmap.interfaces.STAGE_PROTOCOLS`).
        name: the name selected in configs (``normal_estimator=onnx``).
        factory: ``factory(config) -> implementation``.
        config_class: a dataclass whose fields are the component's settings.
        package: distribution (or module) that registered it.
        description: one line for ``dmap-plugins``.
    """

    stage: str
    name: str
    factory: Callable[[Any], Any]
    config_class: type
    package: str
    description: str = ""

    def config_fields(self) -> list[tuple[str, str, Any]]:
        """``(field, type, default)`` of the config dataclass (``'???'`` for required)."""
        out = []
        for f in dataclasses.fields(self.config_class):
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                default = f.default_factory()  # type: ignore[misc]
            else:
                default = "???"
            type_name = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
            out.append((f.name, type_name, default))
        return out


class ComponentRegistry:
    """Name-to-factory table, keyed by ``(stage, name)``.

    Plugins receive an instance in ``dmap_register_components`` and call :meth:`add`.
    """

    def __init__(self) -> None:
        self._components: dict[tuple[str, str], Component] = {}
        self._current_package = "unknown"

    def add(
        self,
        stage: str,
        name: str,
        factory: Callable[[Any], Any],
        config_class: type,
        description: str = "",
    ) -> None:
        """Register a component.

        Args:
            stage: one of :data:`STAGES`.
            name: the selectable name; letters, digits, ``_`` and ``-``.
            factory: called with an instance of ``config_class`` (or a DictConfig of it).
            config_class: a dataclass; it must have a ``name: str`` field, which holds the
                component name once stored in Hydra's ConfigStore.
            description: one line for listings.

        Raises:
            ConfigError: unknown stage, bad name, duplicate, or a config class that is not a
                dataclass.
        """
        if stage not in STAGE_PROTOCOLS:
            raise ConfigError(f"cannot register {name!r}: unknown stage {stage!r}; stages: {', '.join(STAGES)}")
        if not name or not all(c.isalnum() or c in "_-" for c in name):
            raise ConfigError(f"cannot register {stage} {name!r}: names use letters, digits, '_' and '-'")
        if not dataclasses.is_dataclass(config_class):
            raise ConfigError(f"cannot register {stage} {name!r}: config_class must be a dataclass")
        if "name" not in {f.name for f in dataclasses.fields(config_class)}:
            raise ConfigError(f"cannot register {stage} {name!r}: its config dataclass needs a 'name: str' field")
        key = (stage, name)
        if key in self._components:
            other = self._components[key].package
            raise ConfigError(
                f"duplicate {stage} {name!r}: registered by {other} and again by {self._current_package}; "
                "rename one of them"
            )
        self._components[key] = Component(stage, name, factory, config_class, self._current_package, description)

    def get(self, stage: str, name: str) -> Component:
        """Look up a component; unknown names fail with the list of known ones."""
        if stage not in STAGE_PROTOCOLS:
            raise UnknownComponentError(f"unknown stage {stage!r}; stages: {', '.join(STAGES)}")
        try:
            return self._components[(stage, name)]
        except KeyError:
            known = ", ".join(self.names(stage)) or "(none)"
            raise UnknownComponentError(
                f"unknown {stage} {name!r}; registered names: {known} (run dmap-plugins to see them all)"
            ) from None

    def names(self, stage: str) -> list[str]:
        """Registered names of ``stage``, sorted."""
        return sorted(n for (s, n) in self._components if s == stage)

    def __iter__(self) -> Iterator[Component]:
        return iter(sorted(self._components.values(), key=lambda c: (STAGES.index(c.stage), c.name)))

    def __len__(self) -> int:
        return len(self._components)

    def config(self, stage: str, node: Any) -> Any:
        """The config dataclass instance of the component that ``node`` selects for ``stage``.

        Args:
            stage: one of :data:`STAGES`.
            node: a component's config dataclass instance (returned as it is), a mapping of its
                settings with its ``name`` (a dict, or an OmegaConf node of a composed config,
                resolved here), or a bare name (the component's defaults).

        Raises:
            UnknownComponentError: no component of that name.
            ConfigError: a setting the component does not have, or a missing required value.
        """
        if isinstance(node, str):
            return self.get(stage, node).config_class(name=node)
        if dataclasses.is_dataclass(node) and not isinstance(node, type):
            self.get(stage, getattr(node, "name"))
            return node
        data = _plain_mapping(node, stage)
        component = self.get(stage, data.get("name", ""))
        known = {f.name for f in dataclasses.fields(component.config_class)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{stage} {component.name!r} has no setting {unknown[0]!r}; settings: "
                              f"{', '.join(sorted(known))}")
        return component.config_class(**data)

    def create(self, stage: str, config: Any) -> Any:
        """Build the implementation selected by ``config.name`` for ``stage``.

        Args:
            stage: one of :data:`STAGES`.
            config: the component's config dataclass instance, a dict of it with its ``name``, or a
                bare name (its defaults).

        Raises:
            UnknownComponentError: no component of that name.
            PluginError: the built object lacks a method of the stage's protocol, or one of its
                methods cannot be called with the protocol's arguments (:func:`check_implementation`).
        """
        if isinstance(config, str):
            config = self.config(stage, config)
        name = config["name"] if isinstance(config, dict) else getattr(config, "name")
        component = self.get(stage, name)
        impl = component.factory(config)
        check_implementation(stage, impl, f"plugin {component.package}: {stage} {name!r}")
        return impl


def _plain_mapping(node: Any, stage: str) -> dict[str, Any]:
    """A dict of ``node``'s settings (an OmegaConf node resolved, its missing values refused)."""
    if type(node).__module__.startswith("omegaconf"):
        from omegaconf import OmegaConf
        from omegaconf.errors import MissingMandatoryValue

        try:
            return OmegaConf.to_container(node, resolve=True, throw_on_missing=True)  # type: ignore[return-value]
        except MissingMandatoryValue as exc:
            key = getattr(exc, "full_key", "") or stage
            raise ConfigError(f"missing required value {key}: set it on the command line, e.g. {key}=...") from None
    if isinstance(node, dict):
        return dict(node)
    raise ConfigError(f"{stage}: expected a component config (a dataclass, a mapping with 'name' or a name), "
                      f"got {type(node).__name__}")


def protocol_methods(stage: str) -> dict[str, inspect.Signature]:
    """The methods a ``stage`` implementation must have, with the protocol's signatures.

    Args:
        stage: one of :data:`STAGES`.

    Returns:
        method name -> its signature in :data:`dmap.interfaces.STAGE_PROTOCOLS` (``self`` removed).
    """
    proto = STAGE_PROTOCOLS[stage]
    methods: dict[str, inspect.Signature] = {}
    for cls in reversed(proto.__mro__):
        if cls.__module__ in ("builtins", "typing", "typing_extensions"):
            continue
        for attr, value in vars(cls).items():
            if not attr.startswith("_") and inspect.isfunction(value):
                sig = inspect.signature(value)
                methods[attr] = sig.replace(parameters=list(sig.parameters.values())[1:])
    return methods


def check_implementation(stage: str, impl: Any, where: str | None = None) -> None:
    """Check that ``impl`` can serve as ``stage``: every protocol method is there and takes the
    protocol's arguments.

    A method is compatible when it can be called the way the protocol declares it: with every
    positional parameter passed by position and every keyword-only one by name, with and without
    the parameters the protocol gives defaults. Extra parameters of the implementation must have
    defaults. Methods whose signature Python cannot read (C extensions) are only checked for being
    callable.

    Args:
        stage: one of :data:`STAGES`.
        impl: what the component's factory returned.
        where: how the message names the component (default: the stage and the class).

    Raises:
        PluginError: one line naming the component, the method and what is wrong.
    """
    where = where or stage
    cls = type(impl).__name__
    if callable(getattr(impl, "begin", None)):
        raise PluginError(f"{where}: {cls} defines begin(), which dmap no longer calls; per-input data comes in "
                          "the ctx argument of every stage method (dmap.types.RunContext): read it there and "
                          "remove begin")
    for method_name, expected in protocol_methods(stage).items():
        call = f"{method_name}{_call_text(expected)}"
        method = getattr(impl, method_name, None)
        if method is None:
            raise PluginError(f"{where}: {cls} has no method {call}, which the {stage} stage calls; add it "
                              f"(dmap.interfaces.{STAGE_PROTOCOLS[stage].__name__})")
        if not callable(method):
            raise PluginError(f"{where}: {cls}.{method_name} is not callable; the {stage} stage calls {call}")
        try:
            actual = inspect.signature(method)
        except (TypeError, ValueError):
            continue
        problem = _call_problem(expected, actual)
        if problem:
            if "ctx" in expected.parameters and "ctx" not in actual.parameters:
                problem += "; every stage method takes the run context last (ctx: dmap.types.RunContext)"
            raise PluginError(f"{where}: {cls}.{method_name}{_call_text(actual)} cannot be called as {call}: {problem}")


def _call_text(sig: inspect.Signature) -> str:
    """``(a, b, *, c)``: the parameter names of a signature, without annotations and defaults."""
    return str(sig.replace(parameters=[p.replace(annotation=p.empty, default=p.empty) for p in sig.parameters.values()],
                           return_annotation=inspect.Signature.empty))


def _call_problem(expected: inspect.Signature, actual: inspect.Signature) -> str | None:
    """Why ``actual`` does not accept the calls ``expected`` declares, or ``None``."""
    params = list(expected.parameters.values())
    calls = [params]
    required = [p for p in params if p.default is p.empty]
    if len(required) < len(params):
        calls.append(required)
    for used in calls:
        args = [p.name for p in used if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        kwargs = {p.name: p.name for p in used if p.kind == p.KEYWORD_ONLY}
        try:
            actual.bind(*args, **kwargs)
        except TypeError as exc:
            return str(exc)
    return None


def _entry_points() -> Iterable[metadata.EntryPoint]:
    return metadata.entry_points(group=ENTRY_POINT_GROUP)


def _dist_name(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return dist.metadata["Name"] if dist is not None else ep.value.split(":")[0]


def build_plugin_manager(
    autoload: bool | None = None,
    extra_plugins: Iterable[Any] = (),
) -> tuple[pluggy.PluginManager, dict[str, str]]:
    """Create the pluggy manager and load plugins.

    Args:
        autoload: load third-party entry points; default: unless ``DMAP_DISABLE_PLUGIN_AUTOLOAD``
            is set to a non-empty value other than ``0``.
        extra_plugins: plugin modules/objects to register as well (tests use this).

    Returns:
        The plugin manager and a map from plugin name to the package that provides it.
    """
    if autoload is None:
        autoload = os.environ.get(AUTOLOAD_ENV, "") in ("", "0")
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    packages: dict[str, str] = {}
    builtin_found = False
    for ep in _entry_points():
        dist = _dist_name(ep)
        is_builtin = dist == DIST_NAME
        if not (autoload or is_builtin):
            continue
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken third-party plugin must not kill the command
            warnings.warn(
                f"dmap plugin {ep.name!r} from package {dist!r} failed to load and was skipped: "
                f"{type(exc).__name__}: {exc}",
                RuntimeWarning,
                stacklevel=2,
            )
            continue
        if pm.is_registered(plugin):
            continue
        pm.register(plugin, name=f"{dist}:{ep.name}")
        packages[f"{dist}:{ep.name}"] = dist
        builtin_found |= is_builtin
    if not builtin_found:
        warnings.warn(
            f"dmap's built-in plugins are not in the {ENTRY_POINT_GROUP!r} entry-point group, so no stage "
            "has an implementation; install dmap (pip install -e .) to register them",
            RuntimeWarning,
            stacklevel=2,
        )
    for i, plugin in enumerate(extra_plugins):
        if not pm.is_registered(plugin):
            name = getattr(plugin, "__name__", f"extra{i}")
            pm.register(plugin, name=f"extra:{name}")
            packages[f"extra:{name}"] = name
    pm.check_pending()
    return pm, packages


def build_registry(autoload: bool | None = None, extra_plugins: Iterable[Any] = ()) -> ComponentRegistry:
    """Build a registry filled by every loaded plugin (see :func:`build_plugin_manager`)."""
    pm, packages = build_plugin_manager(autoload, extra_plugins)
    registry = ComponentRegistry()
    for plugin_name, plugin in pm.list_name_plugin():
        impl = getattr(plugin, "dmap_register_components", None)
        if impl is None:
            continue
        registry._current_package = packages.get(plugin_name, plugin_name)
        try:
            impl(registry=registry)
        except Exception as exc:
            if packages.get(plugin_name) == DIST_NAME or plugin_name.startswith("extra:"):
                raise
            warnings.warn(
                f"dmap plugin {plugin_name!r} failed while registering components and was skipped: "
                f"{type(exc).__name__}: {exc}",
                RuntimeWarning,
                stacklevel=2,
            )
    registry._current_package = "unknown"
    registry.plugin_manager = pm  # type: ignore[attr-defined]
    return registry


_DEFAULT: ComponentRegistry | None = None


def default_registry() -> ComponentRegistry:
    """The process-wide registry (built on first use)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = build_registry()
    return _DEFAULT


def resolve_asset(uri: str, registry: ComponentRegistry | None = None) -> str:
    """Resolve an asset URI through the ``dmap_resolve_asset`` hook; plain paths pass through."""
    if "://" not in uri:
        return uri
    pm = getattr(registry or default_registry(), "plugin_manager")
    path = pm.hook.dmap_resolve_asset(uri=uri)
    if path is None:
        raise ConfigError(f"no plugin provides the asset {uri!r}; give a file path instead")
    return str(path)
