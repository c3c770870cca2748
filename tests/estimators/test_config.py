import json

import pytest

from handgraph.estimators.config import ConfigError, EstimatorConfig, load_config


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
