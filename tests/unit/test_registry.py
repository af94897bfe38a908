"""Plugin discovery: entry points, namespaces, duplicates, failures, no loading on import."""

import importlib.metadata as md
import subprocess
import sys
from pathlib import Path

import pytest

from qdffdt_bench.contract.registry import Registry, load_plugins
from qdffdt_bench.util.errors import PluginError, UnknownNameError


def ep(name, value):
    return md.EntryPoint(name=name, value=value, group="qdffdt_bench.plugins")


def test_in_tree_plugin_is_an_entry_point():
    names = {e.name: e.value for e in md.entry_points(group="qdffdt_bench.plugins")}
    assert names.get("toy") == "qdffdt_toy:register"


def test_load_plugins_from_entry_points():
    reg = load_plugins(Registry(), [ep("toy", "qdffdt_toy:register")])
    assert reg.suites.names() == ["toy"] and reg.suites.owner["toy"] == "toy"
    assert reg.suite("toy").name == "toy"


def test_broken_plugin_fails_loudly_naming_it():
    with pytest.raises(PluginError, match=r"plugin 'ghost' \(no_such_module:register\) failed to import"):
        load_plugins(Registry(), [ep("ghost", "no_such_module:register")])

    def boom(reg):
        raise RuntimeError("kaput")

    with pytest.raises(PluginError, match=r"plugin 'boom' .*failed in register\(\): RuntimeError\('kaput'\)"):
        Registry().register_plugin("boom", boom)


def test_duplicates_and_namespaces():
    reg = Registry()
    reg.register_plugin("toy", lambda r: r.suites.add("toy", object))
    with pytest.raises(PluginError, match="duplicate plugin 'toy'"):
        reg.register_plugin("toy", lambda r: None)
    with pytest.raises(PluginError, match="duplicate suite 'toy2': registered by 'toy2' and again by 'toy2'"):
        reg.register_plugin("toy2", lambda r: r.suites.add("toy2", object) or r.suites.add("toy2", object))
    with pytest.raises(PluginError, match="plugin 'x' may only register suites named 'x' or 'x/...', not 'y'"):
        reg.register_plugin("x", lambda r: r.suites.add("y", object))
    with pytest.raises(PluginError, match="plugin 'z' may only register encoders named 'z/...'"):
        reg.register_plugin("z", lambda r: r.encoders.add("vector", object))
    reg.register_plugin("w", lambda r: r.encoders.add("w/tiny", object))
    assert "w/tiny" in reg.encoders


def test_lazy_factories_and_did_you_mean():
    reg = Registry()
    assert reg.encoders.get("vector").__name__ == "VectorEncoder"
    reg.register_plugin("bad", lambda r: r.encoders.add("bad/enc", "nowhere.module:Thing"))
    with pytest.raises(PluginError, match="encoder 'bad/enc' of plugin 'bad': cannot import"):
        reg.encoders.get("bad/enc")
    with pytest.raises(UnknownNameError, match="Did you mean: nature_cnn"):
        reg.encoders.get("nature-cnn")


def test_import_loads_no_plugin():
    code = "import sys, qdffdt_bench, qdffdt_bench.cli; print('qdffdt_toy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_plugin_command_groups_are_named_after_the_plugin_and_mounted_by_the_program():
    reg = Registry()
    with pytest.raises(PluginError, match="plugin 'p' may only register commands named 'p', not 'p/x'"):
        reg.register_plugin("p", lambda r: r.commands.add("p/x", object))
    import typer
    from typer.testing import CliRunner

    from qdffdt_bench.cli import app_with_plugins

    group = typer.Typer()

    @group.command()
    def hello(name: str = "world") -> None:
        print(f"hello {name}")

    @group.command()
    def bye() -> None:
        print("bye")

    reg.register_plugin("greeter", lambda r: r.commands.add("greeter", group))
    res = CliRunner().invoke(app_with_plugins(reg), ["greeter", "hello", "--name", "plugin"])
    assert res.exit_code == 0 and res.output.strip() == "hello plugin"
    # the real program: the mujoco plugin's group is on `qdffdt-bench --help`, loaded at start-up
    out = subprocess.run([sys.executable, "-m", "qdffdt_bench.cli", "mujoco", "behavior", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "export-replay" in out and "train" in out


def test_every_in_tree_suite_ships_its_files_in_its_own_package(registry):
    """A suite's spec file, sweeps and behaviour assets are its plugin package's data, next to its code (as a
    third-party plugin ships them), never the core's or the repository's top level."""
    import importlib

    from conftest import REPO

    for name in registry.suites.names():
        if registry.suites.owner[name] == "builtin" or registry.missing(registry.suites.owner[name]):
            continue
        suite = registry.suite(name)
        package = Path(importlib.import_module(type(suite).__module__).__file__).parent
        assert suite.spec_path.parent == package and suite.spec_path.is_file(), (name, suite.spec_path)
        assert all(p.parent == package / "sweeps" for p in suite.sweep_files().values()), name
    assert not (REPO / "specs").exists() and not (REPO / "behavior").exists()


def test_a_plugin_stopped_in_register_is_named(tmp_path, monkeypatch):
    """Ctrl-C on a plugin that hangs in register() (or one that raises KeyboardInterrupt there) printed a
    traceback through the loader: the interrupt now says which plugin it stopped in and how to go without it."""
    (tmp_path / "stuckmod.py").write_text("def register(registry):\n    raise KeyboardInterrupt\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(KeyboardInterrupt, match=r"while loading plugin 'stuck' \(stuckmod:register\): its import or "
                                                r"register\(\) did not return; QDFFDT_BENCH_DISABLE_PLUGIN_AUTOLOAD=1"):
        load_plugins(Registry(), [ep("toy", "qdffdt_toy:register"), ep("stuck", "stuckmod:register")],
                     skip_broken=True)
