import dataclasses
import json

import pytest

from handgraph.estimators.config import MAX_FRAMES, ConfigError, EstimatorConfig, load_config


def test_defaults_are_valid_and_round_trip_through_dict():
    config = EstimatorConfig()
    assert EstimatorConfig.from_dict(config.to_dict()) == config
    assert config.robust_kernel == "huber" and config.min_confidence == 0.1 and not config.joint_limits


def test_load_toml_and_json(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[estimator]\nrobust_kernel = "cauchy"\nwrist_confidence = 1.0\n')
    assert load_config(toml).robust_kernel == "cauchy"
    js = tmp_path / "c.json"
    js.write_text(json.dumps({"motion_model": "constant_position", "sigma_px": 3.0}))
    config = load_config(js)
    assert config.motion_model == "constant_position" and config.sigma_px == 3.0


@pytest.mark.parametrize(
    "text, needle",
    [
        ("robust_kernel = 'l1'", "robust_kernel"),
        ("temporal_kernel = 'laplace'", "temporal_kernel"),
        ("min_confidence = 2.0", "min_confidence"),
        ("nonsense = 1", "unknown config field"),
        ("sigma_px = 'big'", "sigma_px"),
        ("batch_overlap = 400", "batch_overlap"),
        ("robust_kernel = ", "not valid TOML"),
    ],
)
def test_bad_config_files_name_the_field(tmp_path, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert needle in str(info.value) and "\n" not in str(info.value) and "bad.toml" in str(info.value)


# ---- every number's range ------------------------------------------------------------------

RANGED = {f.name: f.metadata["range"] for f in dataclasses.fields(EstimatorConfig) if "range" in f.metadata}
INTEGERS = {f.name for f in dataclasses.fields(EstimatorConfig) if str(f.type).startswith("int")}
# The fields another one constrains: what they need to take their range's ends.
COMPANIONS = {"batch_window": {"batch_overlap": 0}, "batch_overlap": {"batch_window": MAX_FRAMES}}


def test_every_numeric_field_has_a_range():
    numeric = {f.name for f in dataclasses.fields(EstimatorConfig) if str(f.type).split(" |")[0] in ("int", "float")}
    assert numeric == set(RANGED)


def _ends(name):
    """(low, high) just inside the range, and just outside it."""
    r = RANGED[name]
    if name in INTEGERS:
        return (r.low, r.high), (r.low - 1, r.high + 1)
    below = r.low - 1e-9 if r.low == 0 else r.low * (1 - 1e-9)
    above = r.high * (1 + 1e-9)
    inside = (r.low * (1 + 1e-9) or 1e-12 if r.open_low else r.low, r.high * (1 - 1e-9) if r.open_high else r.high)
    outside = (r.low if r.open_low else below, r.high if r.open_high else above)
    return inside, outside


@pytest.mark.parametrize("name", sorted(RANGED))
def test_non_finite_and_absurd_numbers_are_refused_by_name(name):
    inside, outside = _ends(name)
    for value in inside:
        assert getattr(EstimatorConfig(**{name: value}, **COMPANIONS.get(name, {})), name) == value
    absurd = [float("nan"), float("inf"), float("-inf"), 1e300]
    if RANGED[name].off_at_or_below is None:
        absurd += [-1e300, outside[0]]
    if name in INTEGERS:
        absurd += [10**400, 2.0]  # too big for a float; a float where an integer belongs
    for value in absurd + [outside[1]]:
        with pytest.raises(ConfigError) as info:
            EstimatorConfig(**{name: value}, **COMPANIONS.get(name, {}))
        assert info.value.field == name and name in str(info.value) and len(str(info.value)) < 300, value


def test_switched_off_terms_accept_any_non_positive_number():
    assert EstimatorConfig(bone_sigma=0.0).bone_sigma == 0.0 and EstimatorConfig(bone_sigma=-1e300).bone_sigma == -1e300
    with pytest.raises(ConfigError, match="bone_sigma"):
        EstimatorConfig(bone_sigma=1e-300)


@pytest.mark.parametrize("length", [float("nan"), float("inf"), 35.0, 0.0, 1e-300])
def test_bone_lengths_must_be_finite_lengths_in_metres(length):
    hand = [0.03] * 20
    assert EstimatorConfig(bone_lengths=[hand]).bone_lengths == [hand]
    with pytest.raises(ConfigError, match="bone_lengths"):
        EstimatorConfig(bone_lengths=[hand[:-1] + [length]])


@pytest.mark.parametrize(
    "volume",
    [[1.0, -1.0, -1.0, 1.0, 0.0, 2.0], [0.0, 0.0, -1.0, 1.0, 0.0, 2.0], [-1.0, 1.0], [float("nan")] * 6, [-1.0, 1.0, -1.0, 1.0, 0.0, 2e3], [True] * 6, "room", 2.0],
)
def test_a_monitored_volume_is_a_box_in_metres(volume):
    box = [-1.5, 1.5, -1.0, 1.0, 0.5, 2.5]
    assert EstimatorConfig(monitored_volume=box).monitored_volume == box
    assert EstimatorConfig().monitored_volume is None
    with pytest.raises(ConfigError, match="monitored_volume") as info:
        EstimatorConfig(monitored_volume=volume)
    assert info.value.field == "monitored_volume"


def test_the_same_ranges_apply_to_files(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"sigma_px": 1e300}')
    with pytest.raises(ConfigError, match="sigma_px") as info:
        load_config(path)
    assert info.value.field == "sigma_px"
    path.write_text('{"sigma_velocity": NaN}')  # Python's json reads NaN
    with pytest.raises(ConfigError, match="sigma_velocity"):
        load_config(path)
