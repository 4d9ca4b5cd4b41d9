import pytest

from harness.config import PROFILE_NAMES, load_profile, override
from harness.errors import ConfigError, UnknownNameError


def test_builtin_profiles_load():
    for name in PROFILE_NAMES:
        p = load_profile(name)
        assert p.name == name and p.data.env == "metaworld" and p.data.tasks
    assert load_profile("quick").data.resolution == 64 and load_profile("paper").data.resolution == 256


def test_profile_file_errors_name_key_and_expectation(tmp_path):
    text = (tmp_path / "p.toml")
    base = open(__import__("harness.profiles", fromlist=["x"]).__path__[0] + "/smoke.toml").read()
    text.write_text(base.replace("resolution = 32", 'resolution = "big"'))
    with pytest.raises(ConfigError, match=r"\[data\]: resolution must be int, got 'big'"):
        load_profile("mine", text)
    text.write_text(base.replace("[data]\n", "[data]\ncolour = 3\n"))
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        load_profile("mine", text)
    text.write_text("[data\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_profile("mine", text)
    with pytest.raises(UnknownNameError, match="Did you mean: quick"):
        load_profile("quik")


def test_override_checks_types():
    cfg = load_profile("smoke").data
    assert override(cfg, episodes_per_task=7, tasks=None).episodes_per_task == 7
    with pytest.raises(ConfigError, match="--episodes-per-task must be int"):
        override(cfg, episodes_per_task="7")


def test_a_profile_names_datasets_of_its_own_on_a_platform(tmp_path):
    """``[platforms.<name>]`` with ``env``: a dataset of its own on that platform (a Table 4 row group)."""
    from harness.config import data_config_for

    smoke = load_profile("smoke")
    assert smoke.platform_datasets(["metaworld", "maniskill"]) == ["metaworld", "maniskill", "maniskill-bimanual"]
    assert smoke.platform_datasets(["metaworld"]) == ["metaworld"]  # only on the platforms present
    cfg = data_config_for(smoke, "maniskill-bimanual")
    assert cfg.env == "maniskill" and cfg.tasks == ("TwoRobotStackCube-v1",) and len(cfg.views) == 3
    assert data_config_for(smoke, "maniskill").tasks == ("PickCube-v1",)  # the platform's own table is unchanged
    base = open(__import__("harness.profiles", fromlist=["x"]).__path__[0] + "/smoke.toml").read()
    path = tmp_path / "p.toml"
    path.write_text(base + '\n[platforms.mine]\nenv = 3\n')
    with pytest.raises(ConfigError, match=r"\[platforms.mine\]"):
        load_profile("mine", path)
    path.write_text(base + '\n[platforms.mine]\nenv = "metawrld"\ntasks = ["reach-v3"]\n')
    with pytest.raises(UnknownNameError, match="metaworld"):
        data_config_for(load_profile("mine", path), "mine")
