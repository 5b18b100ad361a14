"""Hydra glue for the console scripts: config store, composition and override checks.

Only the console scripts (``dmap.cli``) use this module; library code never starts Hydra.
Every registered component's config dataclass is stored in Hydra's ConfigStore as the option
``<stage>/<name>``, so a third-party plugin is selectable (``segmenter=my_seg``) with no YAML file
and a wrongly typed override fails at composition.
"""

from __future__ import annotations

import re
from typing import Any, Sequence

from dmap.errors import ConfigError, UnknownComponentError
from dmap.registry import STAGES, ComponentRegistry, default_registry

CONFIG_MODULE = "dmap_conf"
"""Python package holding the YAML configs (the repository's ``conf/`` folder)."""

_stored: set[int] = set()


def store_configs(registry: ComponentRegistry | None = None) -> ComponentRegistry:
    """Store every component's config dataclass in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    registry = registry or default_registry()
    if id(registry) in _stored:
        return registry
    from dmap.pipeline import PipelineSettings

    cs = ConfigStore.instance()
    cs.store(group="pipeline", name="default", node=PipelineSettings, provider="dmap")
    for component in registry:
        node = component.config_class(name=component.name)
        cs.store(group=component.stage, name=component.name, node=node, provider=component.package)
    _stored.add(id(registry))
    return registry


def presets(stage: str) -> list[str]:
    """Names of the YAML presets of ``stage`` in the config package (``conf/<stage>/<name>.yaml``):
    a registered component with other settings, e.g. ``garment_prior=disp_from_skinned``."""
    from importlib.resources import files

    folder = files(CONFIG_MODULE) / stage
    if not folder.is_dir():
        return []
    return sorted(f.name[:-5] for f in folder.iterdir() if f.name.endswith(".yaml"))


_STAGE_OVERRIDE = re.compile(r"^(?:\+|~)?(?P<key>[A-Za-z_][\w]*)=(?P<value>[^=]*)$")


def check_overrides(overrides: Sequence[str], registry: ComponentRegistry) -> None:
    """Reject ``<stage>=<name>`` overrides that name no registered component and no preset.

    Hydra would say so too, but in several lines; this names the known options in one.
    """
    for item in overrides:
        m = _STAGE_OVERRIDE.match(item.strip())
        if not m or m.group("key") not in STAGES:
            continue
        value = m.group("value")
        if any(ch in value for ch in ",()[]*") or value in ("null", ""):
            continue  # sweeps and deletions are left to Hydra
        if value in presets(m.group("key")):
            continue
        try:
            registry.get(m.group("key"), value)
        except UnknownComponentError as exc:
            extra = presets(m.group("key"))
            if not extra:
                raise
            raise UnknownComponentError(str(exc).replace(" (run dmap-plugins",
                                                         f"; presets: {', '.join(extra)} (run dmap-plugins")) from None


def compose(config_name: str, overrides: Sequence[str] = (), registry: ComponentRegistry | None = None) -> Any:
    """Compose a config with Hydra's compose API (tests and scripts; the console scripts compose theirs
    once in ``dmap.cli.common.run_hydra_job``).

    Raises:
        ConfigError: with a one-line message for any composition or validation failure.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    registry = store_configs(registry)
    check_overrides(overrides, registry)
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
            cfg = hydra_compose(config_name=config_name, overrides=list(overrides), return_hydra_config=True)
    except ConfigError:
        raise
    except Exception as exc:  # hydra/omegaconf errors are multi-line; keep the first useful line
        raise ConfigError(one_line_config_error(exc)) from None
    finally:
        GlobalHydra.instance().clear()
    return cfg


def one_line_config_error(exc: BaseException) -> str:
    """Condense a Hydra/OmegaConf error (and its causes) into one actionable line."""
    chain = []
    cur: BaseException | None = exc
    while cur is not None and len(chain) < 5:
        chain.append(cur)
        cur = cur.__cause__ or cur.__context__
    for err in chain:
        lines = [ln.strip() for ln in str(err).strip().splitlines() if ln.strip()]
        if not lines:
            continue
        first = lines[0]
        key = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("full_key:")), "")
        if "expected one of" in first and key:  # an Enum choice (dmap._settings.Choice)
            return f"unknown {key}: {first}"
        if "could not be converted" in first or "Invalid value assigned" in first or "Unsupported" in first:
            return f"wrong type for {key or 'an override'}: {first}; give a value of the field's type"
        if type(err).__name__ == "MissingMandatoryValue" or "Missing mandatory value" in first:
            return f"missing required value {key or first}: set it on the command line, e.g. {key or 'KEY'}=..."
        if "Could not find" in first:
            options = []
            for ln in lines[1:]:
                if ln.startswith("Config search path"):
                    break
                if not ln.startswith("Available"):
                    options.append(ln)
            known = ", ".join(options) if options else "(none)"
            return f"{first.rstrip('.')}; available: {known}"
        if "Could not override" in first or "Could not append" in first or "Key '" in first:
            detail = next((ln for ln in lines[1:] if not ln.startswith(("full_key", "object_type", "reference"))), "")
            return f"{first} {detail}".strip()
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return f"invalid configuration: {lines[0] if lines else type(exc).__name__}"


def require_values(cfg: Any, keys: Sequence[str]) -> None:
    """Fail with one line if any of ``keys`` (dotted, may be subtrees) holds a missing value ``???``."""
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue

    for key in keys:
        parent, _, leaf = key.rpartition(".")
        container = OmegaConf.select(cfg, parent) if parent else cfg
        if container is not None and OmegaConf.is_dict(container) and OmegaConf.is_missing(container, leaf):
            raise ConfigError(f"missing required value {key}: set it on the command line, e.g. {key}=...")
        node = OmegaConf.select(cfg, key, throw_on_missing=False)
        if node is None:
            continue
        missing = _find_missing(cfg, key)
        if missing:
            raise ConfigError(
                f"missing required value {missing}: set it on the command line, e.g. {missing}=..."
            )
        try:
            OmegaConf.to_container(node, resolve=True, throw_on_missing=True) if OmegaConf.is_config(node) else None
        except MissingMandatoryValue as exc:
            raise ConfigError(one_line_config_error(exc)) from None


def _find_missing(cfg: Any, key: str) -> str | None:
    from omegaconf import OmegaConf

    node = OmegaConf.select(cfg, key)
    if not OmegaConf.is_config(node):
        return key if OmegaConf.is_missing(cfg, key) else None
    if OmegaConf.is_dict(node):
        for sub in node:
            if OmegaConf.is_missing(node, sub):
                return f"{key}.{sub}"
            found = _find_missing(cfg, f"{key}.{sub}") if OmegaConf.is_config(node[sub]) else None
            if found:
                return found
    return None
