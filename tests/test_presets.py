"""Presets: shipped bundles of settings, their provenance, and their use by run, bench and CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tslam import presets, run, sweep
from tslam.backends.base import resolve_backend, validate_settings
from tslam.cli import main
from tslam.errors import UsageError
from tslam.robot.simulator import simulate_to_file

ROOT = Path(__file__).resolve().parents[1]

#: The shaft model as the localisation benchmark ran it before presets existed (the known answer).
SHAFT = {
    "localisation_model": "clearance",
    "likelihood_gain": 0.3,
    "resample": "neff",
    "contact_sigma_m": 0.015,
    "contact_floor": 0.05,
    "free_weight": 0.05,
    "free_sigma_m": 0.02,
    "free_floor": 0.1,
    "output": "mean",
}


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    return simulate_to_file(n_whisks=40, seed=5, out=tmp_path_factory.mktemp("log") / "l.npz")


def test_every_preset_loads_with_provenance_and_valid_settings():
    names = presets.names()
    assert {"paper-localisation", "localisation-shaft", "laser"} <= set(names)
    for preset in presets.load_all():
        assert preset.description and preset.provenance
        assert preset.methods, preset.name
        for method, settings in preset.methods.items():
            validate_settings(method, resolve_backend(method), settings)  # raises if wrong


def test_the_shaft_preset_holds_the_selected_model():
    assert presets.load("localisation-shaft").settings_for("pf") == {
        "mode": "localisation",
        "n_particles": 100,
        **SHAFT,
    }


def test_a_preset_extends_another_under_its_own_settings():
    shaft = presets.load("localisation-shaft").settings_for("pf")
    k5 = presets.load("localisation-shaft-k5")
    assert k5.extends == "localisation-shaft"
    assert k5.settings_for("pf") == {**shaft, "proposal_samples": 5}
    assert presets.load("slam-free-scored").settings_for("pf") == {
        "mode": "slam",
        "n_particles": 468,
        "free_weight": 1.0,
    }


def test_the_laser_preset_is_laser_yaml_backends():
    from tslam import laser

    config = laser.load_config()
    preset = presets.load("laser")
    assert preset.settings_for("pf") == config.backend_settings("pf")
    assert preset.settings_for("graph") == config.backend_settings("graph")
    assert preset.settings_for("pf")["proposal"] == "scan-match"


def test_unknown_preset_or_method_is_a_usage_error_naming_the_choices():
    with pytest.raises(UsageError, match="unknown preset 'nope'.*localisation-shaft"):
        presets.load("nope")
    with pytest.raises(UsageError, match="not for method 'graph'"):
        presets.load("localisation-shaft").settings_for("graph")


@pytest.mark.parametrize(
    "name, mode, n_particles, want",
    [
        (
            "pf_localisation",
            "localisation",
            100,
            {"likelihood_gain": 1.0, "resample": "every-step"},
        ),
        (
            "pf_localisation_tempered",
            "localisation",
            100,
            {"likelihood_gain": 0.2, "resample": "neff"},
        ),
        ("pf_localisation_shaft", "localisation", 100, SHAFT),
        ("pf_localisation_shaft_k5", "localisation", 100, {**SHAFT, "proposal_samples": 5}),
        (
            "pf_localisation_shaft_regularised",
            "localisation",
            100,
            {**SHAFT, "regularise_bandwidth": 0.2},
        ),
        ("pf_slam", "slam", 468, {"free_weight": None}),
        ("pf_slam_free_scored", "slam", 468, {"free_weight": 1.0}),
        ("pf_mapping", "mapping", 100, {}),
    ],
)
def test_the_accuracy_sweeps_run_the_selected_settings(name, mode, n_particles, want):
    spec = sweep.load_spec_file(ROOT / "benchmarks" / "sweeps" / f"{name}.yaml")
    tasks = sweep.expand(spec, check_logs=False)
    assert {t.log for t in tasks} == {"shrewbot-arena"}
    effective = validate_settings("pf", resolve_backend("pf"), tasks[0].settings)
    assert effective["mode"] == mode and effective["n_particles"] == n_particles
    for key, value in want.items():
        assert effective[key] == value, key
    assert all(t.settings == tasks[0].settings for t in tasks)
    assert sorted(t.seed for t in tasks) == list(range(len(tasks)))  # filter seeds 0, 1, ...


def test_a_run_with_a_preset_uses_and_records_it_and_explicit_settings_win(short_log, tmp_path):
    res = run.run(short_log, "pf", {"n_particles": 7}, seed=1, preset="localisation-shaft")
    for key, value in SHAFT.items():
        assert res.settings[key] == value
    assert res.settings["mode"] == "localisation"
    assert res.settings["n_particles"] == 7  # given: wins over the preset's 100
    assert res.preset == presets.load("localisation-shaft").record("pf")
    res.save(tmp_path / "r")
    saved = json.loads((tmp_path / "r" / "result.json").read_text())
    assert saved["preset"]["name"] == "localisation-shaft"
    assert run.RunResult.load(tmp_path / "r").preset == res.preset
    plain = run.run(short_log, "pf", {"n_particles": 7}, seed=1)
    assert plain.preset is None and plain.settings["mode"] == "slam"


def test_the_cli_takes_a_preset_on_run(short_log, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(
        ["run", "--method", "pf", "--log", str(short_log), "--preset", "paper-localisation",
         "--particles", "5", "--out", str(out), "--quiet"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    saved = json.loads((out / "result.json").read_text())
    assert saved["preset"] == {
        "name": "paper-localisation",
        "settings": {"mode": "localisation", "n_particles": 100},
    }
    assert saved["settings"]["mode"] == "localisation"
    assert saved["settings"]["n_particles"] == 5


def test_a_sweep_puts_the_preset_under_its_settings_and_grid(short_log):
    spec = sweep.SweepSpec(
        logs=[str(short_log)],
        methods=["dead-reckoning", "pf"],
        grid={"n_particles": [3, 4]},
        settings={"pf": {"likelihood_gain": 0.5}},
        preset="localisation-shaft",
    )
    tasks = sweep.expand(spec)
    pf_tasks = [t for t in tasks if t.method == "pf"]
    assert [t.settings["n_particles"] for t in pf_tasks] == [3, 4]
    for t in pf_tasks:
        assert t.preset == "localisation-shaft"
        assert t.settings["likelihood_gain"] == 0.5  # the sweep's own setting wins
        assert t.settings["localisation_model"] == "clearance"
    assert [t.preset for t in tasks if t.method == "dead-reckoning"] == [None]
    assert spec.identity()["preset"] == "localisation-shaft"


def test_a_sweep_without_a_preset_keeps_its_old_identity(short_log):
    spec = sweep.SweepSpec(logs=[str(short_log)], methods=["pf"])
    assert "preset" not in spec.identity()


def test_a_preset_for_none_of_the_sweeps_methods_is_refused(short_log):
    spec = sweep.SweepSpec(
        logs=[str(short_log)], methods=["dead-reckoning"], preset="localisation-shaft"
    )
    with pytest.raises(UsageError, match="none of the sweep's methods"):
        sweep.expand(spec)
