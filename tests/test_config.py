"""Config loading: every preset loads, and bad input is rejected at load with the key and reason."""

import math
import re
from pathlib import Path

import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.presets import parse_overrides


def write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def paper_text(paper_toml):
    return paper_toml.read_text()


@pytest.mark.parametrize("preset", ["paper", "paper-1khz", "retuned", "best"])
def test_every_preset_loads_with_its_rates(paper_toml, preset):
    cfg = config.load(paper_toml, preset)
    assert cfg.preset == preset
    assert cfg.rates.outer_hz == 100.0
    if preset == "paper":
        assert cfg.rates.inner_hz == cfg.rates.plant_hz == 100.0
    else:
        assert cfg.rates.inner_hz >= 1000.0 and cfg.rates.plant_hz >= 1000.0


def test_paper_numbers_are_the_papers(paper_toml):
    cfg = config.load(paper_toml, "paper")
    assert cfg.model.mass_kg == 2.0 and cfg.plant.mass_kg == 1.6
    assert cfg.attitude.inertia_kg_m2 == (0.006, 0.01, 0.01)
    assert cfg.plant.inertia_kg_m2 == (0.0048, 0.008, 0.008)
    assert cfg.plant.drag_kg_s == (0.0005,) * 3
    assert cfg.plant.force_disturbance_n.bias == (0.16,) * 3
    assert cfg.plant.force_disturbance_n.amplitude == (0.08,) * 3
    assert cfg.plant.torque_disturbance_n_m.bias == (0.001,) * 3
    assert cfg.plant.torque_disturbance_n_m.amplitude == (0.0005,) * 3
    assert cfg.bounds.lower_m == (-2.2,) * 3 and cfg.bounds.upper_m == (2.2,) * 3
    assert cfg.limits.max_tilt_rad == pytest.approx(math.radians(45))
    assert cfg.backstepping.k1 == (5.0, 5.0, 2.0) and cfg.backstepping.k2 == (2.0, 2.0, 2.0)
    assert cfg.attitude.k3 == (0.2, 0.2, 4.0) and cfg.attitude.k4 == (1.0, 1.0, 10.0)
    assert cfg.backstepping.adapt_lambda == cfg.attitude.adapt_lambda == 0.001
    assert cfg.backstepping.adapt_sigma == cfg.attitude.adapt_sigma == 0.001
    assert cfg.duration_s == 50.0
    assert cfg.initial_position_enu_m == (0.0, 0.0, 0.0)
    r = cfg.reference.sample(2.0)
    assert r.pos_enu_m == pytest.approx((2 * math.sin(1.0), 1.5 * math.cos(1.0), math.atan(0.2)))
    assert r.yaw_enu_rad == pytest.approx(0.1 * math.sin(0.2))


@pytest.mark.parametrize(
    "old, new, pattern",
    [
        ("k1 = [5.0, 5.0, 2.0]", "k1 = [5.0, 5.0, 2.0]\nk7 = 1.0", r"position\.k7: unknown key"),
        ("[pd]", "[pid]\nkp = 1\n[pd]", r"pid: unknown section"),
        ("mass_kg = 2.0\n", "", r"model\.mass_kg: missing"),
        ("k2 = [2.0, 2.0, 2.0]", "k2 = [2.0, 0.0, 2.0]", r"position\.k2: must be > 0"),
        ("k3 = [0.2, 0.2, 4.0]", "k3 = [0.2, -0.2, 4.0]", r"attitude\.k3: must be > 0"),
        (
            "lower_m = [-2.2, -2.2, -2.2]",
            "lower_m = [-2.2, 3.0, -2.2]",
            r"lower_m\[1\] = 3\.0 must be below upper_m\[1\]",
        ),
        ("upper_m = [2.2, 2.2, 2.2]", "upper_m = [1.5, 2.2, 2.2]", r"trajectory spans .* on x, which is not inside"),
        ("mass_kg = 2.0", 'mass_kg = "two"', r"model\.mass_kg: expected a number"),
        ("k1 = [5.0, 5.0, 2.0]", "k1 = [5.0, 5.0]", r"position\.k1: expected a number or a list of 3"),
        ('form = "centered"', 'form = "round"', r"bounds\.form: expected one of"),
        ("max_tilt_deg = 45.0", "max_tilt_deg = 95.0", r"max_tilt_deg: must be <= 89"),
        (
            "inner_hz = 100.0, plant_hz = 100.0 }",
            "inner_hz = 100.0, plant_hz = 150.0 }",
            r"plant_hz: must be an integer multiple",
        ),
        (
            "initial_position_m = [0.0, 0.0, 0.0]",
            "initial_position_m = [0.0, 0.0, 2.5]",
            r"initial_position_m: .* not inside",
        ),
    ],
)
def test_bad_configs_are_rejected_with_key_and_reason(tmp_path, paper_toml, old, new, pattern):
    text = paper_text(paper_toml)
    assert old in text
    p = write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=pattern):
        config.load(p, "paper")


def test_paper_barrier_form_needs_zero_inside_the_bounds(tmp_path, paper_toml):
    text = paper_text(paper_toml).replace('form = "centered"', 'form = "paper"')
    text = text.replace("lower_m = [-2.2, -2.2, -2.2]", "lower_m = [-2.2, -2.2, 0.5]")
    text = text.replace("initial_position_m = [0.0, 0.0, 0.0]", "initial_position_m = [0.0, 0.0, 1.0]")
    text = text.replace("amplitude_z_m = 1.0", "amplitude_z_m = 1.0\n")
    text = text.replace('trajectory = "paper"', 'trajectory = "hover"')
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match="not monotonic"):
        config.load(p, "paper")


def test_unknown_preset_missing_file_and_bad_toml(tmp_path, paper_toml):
    with pytest.raises(
        ConfigError,
        match=r"no preset 'fastest' \(presets: paper, paper-1khz, retuned, best, path, path-timed, path-square\)",
    ):
        config.load(paper_toml, "fastest")
    with pytest.raises(ConfigError, match="no such config file"):
        config.load(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(write(tmp_path, "[scenario\n"))


def test_preset_values_are_validated_too(tmp_path, paper_toml):
    text = paper_text(paper_toml) + "\n[presets.bad]\nposition = { k9 = 1.0 }\n"
    with pytest.raises(ConfigError, match=re.escape("[bad] position.k9: unknown key")):
        config.load(write(tmp_path, text), "bad")


def test_overrides_apply_and_are_validated(paper_toml):
    cfg = config.load(
        paper_toml, "retuned", overrides=parse_overrides(["position.adapt_lambda=0.5", "scenario.duration_s=5"])
    )
    assert cfg.backstepping.adapt_lambda == 0.5 and cfg.duration_s == 5.0
    with pytest.raises(ConfigError, match="position.adapt_lambda: must be >= 0"):
        config.load(paper_toml, "retuned", overrides=parse_overrides(["position.adapt_lambda=-1"]))
    with pytest.raises(ConfigError, match="expected SECTION.KEY=VALUE"):
        parse_overrides(["adapt_lambda"])


def test_default_preset_is_best(paper_toml):
    assert config.load(paper_toml).preset == "best"


def test_a_preset_extends_another(tmp_path):
    base = Path("configs/px4-sih.toml").read_text()
    path = tmp_path / "c.toml"
    path.write_text(base + '\n[presets.a]\nextends = "circle"\nscenario = { duration_s = 7.0 }\n'
                    '[presets.b]\nextends = "a"\n[presets.c]\nextends = "d"\n[presets.d]\nextends = "c"\n'
                    '[presets.e]\nextends = "nope"\n')  # fmt: skip
    circle = config.load(path, "circle")
    b = config.load(path, "b")
    assert b.duration_s == 7.0 and b.bounds == circle.bounds and b.reference == circle.reference
    with pytest.raises(ConfigError, match="circle: c -> d -> c"):
        config.load(path, "c")
    with pytest.raises(ConfigError, match="extends 'nope', which is not a preset"):
        config.load(path, "e")
