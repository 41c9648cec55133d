"""tslam list / tslam settings, and every command's help showing its options' defaults."""

from __future__ import annotations

import argparse
import json

import pytest

from tslam import catalog, datasets, presets
from tslam.backends.base import BUILTIN, resolve_backend, settings_model
from tslam.backends.particle_filter import Settings as PfSettings
from tslam.cli import build_parser, main
from tslam.commands import DefaultsFormatter
from tslam.errors import UsageError
from tslam.robot import datafile


@pytest.mark.parametrize("kind", catalog.KINDS)
def test_list_prints_every_item_of_its_kind(kind, capsys):
    expected = {
        "datasets": [*datasets.SIMULATED, *datasets.REAL],
        "methods": list(BUILTIN),
        "presets": presets.names(),
        "arenas": datafile.packaged("arenas"),
        "arrays": datafile.packaged("arrays"),
    }[kind]
    assert main(["list", kind, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == expected
    assert all(r["what"] for r in rows), "every item says what it is"
    assert main(["list", kind]) == 0
    text = capsys.readouterr().out
    assert all(name in text for name in expected)


def test_list_datasets_names_the_cache_and_presets_their_provenance(capsys):
    main(["list", "datasets"])
    assert str(datasets.cache_dir()) in capsys.readouterr().out
    main(["list", "presets"])
    text = capsys.readouterr().out
    for preset in presets.load_all():
        assert f"{preset.name}: {preset.provenance}" in text


def test_list_of_an_unknown_kind_is_a_usage_error(capsys):
    assert main(["list", "widgets"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_settings_come_from_the_model_the_back_end_validates_with():
    rows = catalog.settings("pf")
    assert [r["name"] for r in rows] == list(PfSettings.model_fields)
    by_name = {r["name"]: r for r in rows}
    assert by_name["n_particles"]["default"] == PfSettings().n_particles == 100
    assert by_name["n_particles"]["bounds"] == ">= 1"
    assert by_name["p_prior"]["bounds"] == "> 0, < 1"
    assert by_name["mode"]["type"] == "'slam' | 'localisation' | 'mapping'"
    assert all(r["meaning"] for r in rows), "every pf setting has a description"


@pytest.mark.parametrize("method", list(BUILTIN))
def test_settings_cli_lists_every_setting_and_its_default(method, capsys):
    assert main(["settings", method, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    model = settings_model(resolve_backend(method))
    assert [r["name"] for r in rows] == list(model.model_fields)
    defaults = json.loads(json.dumps(model().model_dump(), default=str))
    assert {r["name"]: r["default"] for r in rows} == defaults


def test_settings_of_an_unknown_method_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown method"):
        catalog.settings("nope")


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def test_every_option_of_every_command_shows_its_default():
    parser = build_parser()
    commands = {"tslam": parser, **_subparsers(parser)}
    assert {"run", "bench", "list", "settings", "table"} <= set(commands)
    missing = []
    for name, command in commands.items():
        formatter = DefaultsFormatter(prog=name)
        for action in command._actions:
            if not action.option_strings or action.default is argparse.SUPPRESS:
                continue
            text = formatter._expand_help(action) if action.help else ""
            if "default" not in text.lower() and "(required)" not in text:
                missing.append(f"{name} {action.option_strings[0]}")
        command.format_help()  # renders without error
    assert not missing, missing


def test_help_shows_a_number_a_flag_and_an_unset_option(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--seed SEED (default: 0)" in text
    assert "no progress bar (default: off)" in text
    assert "(default: not set)" in text
    assert "(required)" in text


def test_a_first_use_simulation_shows_its_progress(monkeypatch, tmp_path, capsys):
    tiny = dict(datasets.SIMULATED["shrewbot-arena"], n_whisks=15)
    monkeypatch.setitem(datasets.SIMULATED, "tiny-arena", tiny)
    monkeypatch.setenv("TSLAM_CACHE", str(tmp_path))
    assert main(["stats", "tiny-arena", "--json"]) == 0
    first = capsys.readouterr()
    assert "simulate shrewbot-arena" in first.err and "whisk" in first.err
    assert len(list(tmp_path.glob("tiny-arena-*.npz"))) == 1
    assert main(["stats", "tiny-arena", "--json"]) == 0  # cached: silent
    again = capsys.readouterr()
    assert "simulate" not in again.err and again.out == first.out
