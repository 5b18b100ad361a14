"""The plugin registry: registration, lookup, duplicates, broken and disabled plugins."""

from __future__ import annotations

import dataclasses
import os
import types
import warnings
from dataclasses import dataclass
from importlib import metadata

import pytest

from dmap import registry as reg
from dmap import hookimpl
from dmap.errors import ConfigError, PluginError, UnknownComponentError
from dmap.registry import STAGES, ComponentRegistry, build_registry


@dataclass
class _Cfg:
    name: str = "x"
    value: int = 3


class _Seg:
    def __init__(self, cfg):
        self.cfg = cfg

    def segment(self, inp, ctx):
        raise NotImplementedError


def _plugin(stage="segmenter", name="mine"):
    mod = types.ModuleType(f"fake_plugin_{name}")

    @hookimpl
    def dmap_register_components(registry):
        registry.add(stage, name, _Seg, _Cfg, "a test plugin")

    mod.dmap_register_components = dmap_register_components
    return mod


def test_builtins_cover_every_stage():
    r = build_registry(autoload=False)
    for stage in STAGES:
        assert r.names(stage), f"no built-in component for {stage}"
    assert {c.package for c in r} == {"dmap"}


def test_add_get_create():
    r = ComponentRegistry()
    r.add("segmenter", "mine", _Seg, _Cfg)
    comp = r.get("segmenter", "mine")
    assert comp.config_fields() == [("name", "str", "x"), ("value", "int", 3)]
    impl = r.create("segmenter", _Cfg(name="mine", value=5))
    assert isinstance(impl, _Seg) and impl.cfg.value == 5


def test_duplicate_rejected():
    r = ComponentRegistry()
    r.add("segmenter", "mine", _Seg, _Cfg)
    with pytest.raises(ConfigError, match="duplicate segmenter 'mine'"):
        r.add("segmenter", "mine", _Seg, _Cfg)


def test_unknown_name_lists_known():
    r = build_registry(autoload=False)
    with pytest.raises(UnknownComponentError) as info:
        r.get("segmenter", "nope")
    msg = str(info.value)
    assert "nope" in msg and "oracle" in msg and "\n" not in msg


@pytest.mark.parametrize("stage,name,cfg,match", [
    ("painter", "x", _Cfg, "unknown stage"),
    ("segmenter", "bad name", _Cfg, "names use"),
    ("segmenter", "x", dict, "must be a dataclass"),
])
def test_add_validates(stage, name, cfg, match):
    with pytest.raises(ConfigError, match=match):
        ComponentRegistry().add(stage, name, _Seg, cfg)


def test_extra_plugin_registers_and_duplicate_in_plugin_raises():
    r = build_registry(autoload=False, extra_plugins=[_plugin()])
    assert "mine" in r.names("segmenter")
    with pytest.raises(ConfigError, match="duplicate"):
        build_registry(autoload=False, extra_plugins=[_plugin(name="oracle")])


class _FakeDist:
    def __init__(self, name):
        self.metadata = {"Name": name}


class _FakeEP:
    def __init__(self, name, dist, loader):
        self.name, self.dist, self._loader, self.value = name, _FakeDist(dist), loader, f"{name}:x"

    def load(self):
        return self._loader()


def test_broken_third_party_warns_with_package(monkeypatch):
    real = list(reg._entry_points())

    def broken():
        raise ImportError("needs a missing library")

    eps = real + [_FakeEP("broken", "acme-broken-plugin", broken), _FakeEP("ok", "acme-ok", lambda: _plugin(name="acme"))]
    monkeypatch.setattr(reg, "_entry_points", lambda: eps)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = build_registry(autoload=True)
    messages = [str(w.message) for w in caught]
    assert any("acme-broken-plugin" in m and "needs a missing library" in m for m in messages)
    assert "acme" in r.names("segmenter")
    assert r.get("segmenter", "acme").package == "acme-ok"


def test_autoload_env_disables_third_party(monkeypatch):
    eps = list(reg._entry_points()) + [_FakeEP("ok", "acme-ok", lambda: _plugin(name="acme"))]
    monkeypatch.setattr(reg, "_entry_points", lambda: eps)
    assert os.environ.get(reg.AUTOLOAD_ENV) == "1"  # tests/conftest.py, for the whole session
    r = build_registry()
    assert "acme" not in r.names("segmenter")
    assert "oracle" in r.names("segmenter")  # dmap's own entry points still load
    monkeypatch.delenv(reg.AUTOLOAD_ENV)
    assert "acme" in build_registry().names("segmenter")


def test_builtins_come_through_entry_points(repo):
    import tomllib

    declared = tomllib.loads((repo / "pyproject.toml").read_text())["project"]["entry-points"][reg.ENTRY_POINT_GROUP]
    eps = [ep for ep in metadata.entry_points(group=reg.ENTRY_POINT_GROUP)
           if ep.dist and ep.dist.metadata["Name"] == reg.DIST_NAME]
    assert {ep.name: ep.value for ep in eps} == declared, "reinstall (pip install -e .) after changing entry points"


def test_no_builtins_without_their_entry_points(monkeypatch):
    # the core names no plugin module: without dmap's entry points nothing is registered, and it says why
    monkeypatch.setattr(reg, "_entry_points", lambda: [])
    with pytest.warns(RuntimeWarning, match="built-in plugins are not in the 'dmap' entry-point group"):
        r = build_registry(autoload=False)
    assert len(r) == 0


def test_project_name_is_written_once():
    import dmap
    from dmap import hookspecs

    assert dmap.hookimpl is hookspecs.hookimpl and hookspecs.hookimpl.project_name == hookspecs.PROJECT
    assert reg.ENTRY_POINT_GROUP == reg.DIST_NAME == hookspecs.PROJECT
    assert reg.AUTOLOAD_ENV == "DMAP_DISABLE_PLUGIN_AUTOLOAD"


class _SegNoMethod:
    def __init__(self, cfg):
        pass


class _SegWrongArity:
    def __init__(self, cfg):
        pass

    def segment(self, image, mask, ctx):
        raise NotImplementedError


class _SegWithoutContext:  # a plugin written for the protocol before the run context
    def __init__(self, cfg):
        pass

    def segment(self, inp):
        raise NotImplementedError


class _SegWithBegin:  # per-input state through the hook dmap no longer calls
    def __init__(self, cfg):
        pass

    def begin(self, inp):
        self.inp = inp

    def segment(self, inp, ctx):
        raise NotImplementedError


class _SegAttribute:
    segment = "not a method"

    def __init__(self, cfg):
        pass


class _SegFlexible:
    def __init__(self, cfg):
        pass

    def segment(self, inp, ctx, *, scale=1.0):  # an extra parameter with a default is fine
        raise NotImplementedError


@pytest.mark.parametrize("impl,needle", [
    (_SegNoMethod, "_SegNoMethod has no method segment(inp, ctx), which the segmenter stage calls"),
    (_SegWrongArity, "_SegWrongArity.segment(image, mask, ctx) cannot be called as segment(inp, ctx): "
                     "missing a required argument: 'ctx'"),
    (_SegWithoutContext, "_SegWithoutContext.segment(inp) cannot be called as segment(inp, ctx): too many "
                         "positional arguments; every stage method takes the run context last (ctx: "
                         "dmap.types.RunContext)"),
    (_SegWithBegin, "_SegWithBegin defines begin(), which dmap no longer calls; per-input data comes in the ctx "
                    "argument of every stage method"),
    (_SegAttribute, "_SegAttribute.segment is not callable"),
])
def test_create_checks_the_protocol_methods(impl, needle):
    r = build_registry(autoload=False, extra_plugins=[_plugin(name="broken")])
    r._components[("segmenter", "broken")] = dataclasses.replace(r.get("segmenter", "broken"), factory=impl)
    with pytest.raises(PluginError) as info:
        r.create("segmenter", _Cfg(name="broken"))
    message = str(info.value)
    assert message.startswith("plugin fake_plugin_broken: segmenter 'broken': ") and needle in message, message
    assert "\n" not in message


def test_create_accepts_compatible_signatures():
    r = ComponentRegistry()
    r.add("segmenter", "flexible", _SegFlexible, _Cfg)
    assert isinstance(r.create("segmenter", _Cfg(name="flexible")), _SegFlexible)
    for stage in STAGES:  # the protocols' own methods pass their own check
        proto = reg.STAGE_PROTOCOLS[stage]
        reg.check_implementation(stage, type("Impl", (proto,), {})())



def test_misspelt_hook_is_caught():
    mod = types.ModuleType("typo_plugin")

    @hookimpl
    def dmap_register_component(registry):  # missing "s"
        pass

    mod.dmap_register_component = dmap_register_component
    with pytest.raises(Exception, match="unknown hook"):
        build_registry(autoload=False, extra_plugins=[mod])
