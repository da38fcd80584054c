"""Tests of :mod:`csc_analysis.scenario`: the Table II preset, validation, TOML, overrides."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from csc_analysis.errors import InvalidArgumentError, ScenarioError
from csc_analysis.scenario import (
    LinkSpec,
    Scenario,
    from_dict,
    known_fields,
    load,
    parse_override,
    preset,
    save,
)
from csc_analysis.scenario import table2 as preset_table2  # the fixture is named table2


def test_table2_values(table2):
    """Table II (``simulation_parameters``) and Sec. II-B's AGV, typed from the paper."""
    s = 0.125
    np.testing.assert_array_equal(table2.plant.a, [[0, 1, 0], [0, 0, 1], [0, 0, -1 / s]])
    np.testing.assert_array_equal(table2.plant.b, [[0], [0], [-1 / s]])
    assert table2.plant.sample_time_s == 0.1
    np.testing.assert_array_equal(table2.weights.q, np.diag([10, 10, 1]))
    np.testing.assert_array_equal(table2.weights.p, np.diag([10, 10, 1]))
    np.testing.assert_array_equal(table2.weights.r, [[1.0]])
    assert table2.control.horizon == 10 and table2.control.rho == 0.999
    np.testing.assert_array_equal(table2.control.initial_state, [-100, 1, 1])
    assert (table2.uplink.snr_db, table2.uplink.theta, table2.uplink.beta) == (30, 0.02, 1)
    assert (table2.downlink.snr_db, table2.downlink.theta, table2.downlink.beta) == (33, 0.04, 1)
    assert table2.uplink.snr_linear == pytest.approx(1000.0, rel=1e-15)
    assert table2.downlink.snr_linear == pytest.approx(10 ** 3.3, rel=1e-15)
    assert (table2.network.c_d, table2.network.total_bandwidth_hz,
            table2.network.d_max_s) == (0.1, 1.5e6, 0.1)
    de = table2.de
    assert (de.population, de.weight, de.crossover, de.max_generations, de.patience,
            de.tol) == (15, 0.5, 0.7, 1000, 5, 0.01)
    assert table2.sensing.bits == 6 and table2.sensing.bits_per == "sample"
    np.testing.assert_array_equal(table2.sensing.box_upper, [100, 60, 220])
    np.testing.assert_array_equal(table2.sensing.box_lower, [-100, -60, -220])
    assert len(table2.assumptions) >= 9 and table2.name == "table2"
    np.testing.assert_allclose(table2.plant.a_tilde, np.eye(3) + 0.1 * table2.plant.a)
    np.testing.assert_allclose(table2.plant.b_tilde, 0.1 * table2.plant.b)


def test_frozen_and_read_only(table2):
    with pytest.raises(dataclasses.FrozenInstanceError):
        table2.network = None
    with pytest.raises(dataclasses.FrozenInstanceError):
        table2.uplink.theta = 1.0
    with pytest.raises(ValueError, match="read-only"):
        table2.plant.a[0, 0] = 5.0


def test_toml_round_trip(tmp_path, table2):
    sc = table2.with_overrides({"control.rho": 0.99, "network.d_max_s": 0.08,
                                "sensing.bits_per": "component"})
    path = tmp_path / "s.toml"
    save(sc, path)
    back = load(path)
    assert back.to_dict() == sc.to_dict()
    assert back.control.rho == 0.99 and back.sensing.bits_per == "component"


def test_overrides_validate_again(table2):
    sc = table2.with_overrides({"uplink.theta": 0.05, "de.population": 20})
    assert sc.uplink.theta == 0.05 and sc.de.population == 20
    assert table2.uplink.theta == 0.02  # the original is untouched
    assert preset_table2(control__rho=0.9).control.rho == 0.9
    with pytest.raises(InvalidArgumentError, match=r"control\.rho"):
        table2.with_overrides({"control.rho": 1.5})


@pytest.mark.parametrize("key", ["control.gamma", "nosuch.rho", "control", "uplink.", ".theta"])
def test_unknown_override(table2, key):
    with pytest.raises(ScenarioError, match="unknown scenario field"):
        table2.with_overrides({key: 1})


def test_parse_override():
    assert parse_override("control.rho=0.99") == ("control.rho", 0.99)
    assert parse_override(" sensing.bits = 5 ") == ("sensing.bits", 5)
    assert parse_override("control.initial_state=[1, 2, 3]") == ("control.initial_state",
                                                                  [1, 2, 3])
    assert parse_override("sensing.bits_per=component") == ("sensing.bits_per", "component")
    for bad in ("control.rho", "=0.9", "control.rhoo=0.9", "rho=0.9"):
        with pytest.raises(ScenarioError):
            parse_override(bad)
    assert "network.total_bandwidth_hz" in known_fields()


@pytest.mark.parametrize("key,value,match", [
    ("network.total_bandwidth_hz", -1.5e6, "total_bandwidth_hz"),
    ("network.total_bandwidth_hz", 0.0, "total_bandwidth_hz"),
    ("network.d_max_s", 0.0, "d_max_s"),
    ("network.d_max_s", -0.1, "d_max_s"),
    ("network.c_d", float("nan"), "c_d"),
    ("uplink.theta", float("inf"), "uplink.theta"),
    ("uplink.snr_db", float("nan"), "uplink.snr_db"),
    ("downlink.beta", 0.0, "downlink.beta"),
    ("control.rho", 0.0, "control.rho"),
    ("control.horizon", 2.5, "control.horizon"),
    ("control.initial_state", [1.0, 2.0], "control.initial_state"),
    ("de.crossover", 1.2, "de.crossover"),
    ("de.crossover", -0.1, "de.crossover"),
    ("de.population", 3, "de.population"),
    ("de.weight", 0.0, "de.weight"),
    ("sensing.bits", 0, "sensing.bits"),
    ("sensing.bits", True, "sensing.bits"),
    ("sensing.bits_per", "byte", "sensing.bits_per"),
    ("sensing.box_lower", [200.0, -60.0, -220.0], "box_lower"),
    ("simulation.seed", -1, "simulation.seed"),
    ("simulation.trials", 0, "simulation.trials"),
    ("weights.r", [[-1.0]], "weights.r"),
    ("weights.q", [[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "weights.q"),
    ("plant.sample_time_s", 0.0, "plant.sample_time_s"),
    ("plant.b", [[0.0], [1.0]], "plant.b"),
])
def test_bad_values(table2, key, value, match):
    with pytest.raises(InvalidArgumentError, match=match):
        table2.with_overrides({key: value})


def test_error_messages_name_range_and_value(table2):
    with pytest.raises(InvalidArgumentError, match=r"network\.d_max_s must be > 0 s, got -0\.1"):
        table2.with_overrides({"network.d_max_s": -0.1})
    with pytest.raises(InvalidArgumentError, match=r"de\.crossover must lie in \[0, 1\], got 1\.2"):
        table2.with_overrides({"de.crossover": 1.2})


def test_malformed_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[network\nc_d = 0.1\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(path)
    with pytest.raises(ScenarioError, match="cannot read"):
        load(tmp_path / "missing.toml")


def test_structurally_bad_files(tmp_path, table2):
    data = table2.to_dict()
    missing = {k: v for k, v in data.items() if k != "network"}
    with pytest.raises(ScenarioError, match=r"\[network\] is missing"):
        from_dict(missing)
    with pytest.raises(ScenarioError, match="unknown scenario section"):
        from_dict({**data, "extra": {}})
    with pytest.raises(ScenarioError, match="unknown field"):
        from_dict({**data, "network": {**data["network"], "w0": 1.0}})
    with pytest.raises(ScenarioError, match="must be a table"):
        from_dict({**data, "network": 3})
    with pytest.raises(ScenarioError, match="missing"):
        from_dict({**data, "network": {"c_d": 0.1}})
    with pytest.raises(ScenarioError):
        from_dict([1, 2])
    with pytest.raises(ScenarioError, match="assumptions must be a list of strings"):
        from_dict({**data, "assumptions": "one long sentence"})  # not split into letters
    with pytest.raises(ScenarioError, match="assumptions must be a list of strings"):
        from_dict({**data, "assumptions": [1, 2]})
    # de and simulation default to Table II's algorithm settings when absent
    sc = from_dict({k: v for k, v in data.items() if k not in ("de", "simulation")})
    assert sc.de.population == 15 and sc.simulation.trials == 500


def test_presets():
    assert preset("table2").to_dict() == preset_table2().to_dict()
    with pytest.raises(ScenarioError, match="unknown preset"):
        preset("table3")


def test_link_spec_params():
    link = LinkSpec(snr_db=20.0, beta=2.0, theta=0.01)
    link._validate("uplink")
    p = link.params
    assert (p.theta, p.beta) == (0.01, 2.0)
    assert p.snr_linear == pytest.approx(100.0, rel=1e-15)


def test_scenario_is_a_value_object(table2):
    assert isinstance(table2, Scenario)
    assert table2.n_states == 3
    assert from_dict(table2.to_dict()).to_dict() == table2.to_dict()


def test_with_overrides_equals_a_rebuild_from_the_toml_layout():
    """with_overrides rebuilds only the changed sections; the result must equal building
    the whole scenario again from its dict layout, and bad values must fail the same way."""
    from csc_analysis.scenario import from_dict, table2

    base = table2()
    over = {"control.rho": 0.9991, "sensing.bits": 5, "network.d_max_s": 0.07,
            "uplink.snr_db": 25.0, "plant.sample_time_s": 0.02, "de.population": 12,
            "simulation.seed": 3}
    data = base.to_dict()
    for key, value in over.items():
        sec, _, fld = key.partition(".")
        data[sec][fld] = value
    assert base.with_overrides(over).to_dict() == from_dict(data).to_dict()
    assert base.to_dict() == table2().to_dict()  # the base is unchanged
    for bad in ({"control.rho": 1.5}, {"sensing.bits": 0}, {"control.nope": 1}):
        with pytest.raises(ValueError) as exc:
            base.with_overrides(bad)
        data = base.to_dict()
        sec, _, fld = next(iter(bad)).partition(".")
        data[sec][fld] = next(iter(bad.values()))
        with pytest.raises(ValueError) as ref:
            from_dict(data)
        assert type(exc.value) is type(ref.value)
