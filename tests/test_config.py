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


def _smoke_text() -> str:
    return open(__import__("harness.profiles", fromlist=["x"]).__path__[0] + "/smoke.toml").read()


def test_model_tables_are_each_models_config_class(tmp_path):
    """``[models.<name>]`` is read into the adapter's ``config_class`` when the profile is read: a typo in the
    model's name or in a key is an error naming the file, the table and the key, with the close names."""
    import re

    from adapters.dworldeval.config import DWorldEvalConfig

    smoke = load_profile("smoke")
    assert isinstance(smoke.model_config("dworldeval"), DWorldEvalConfig)
    assert smoke.model_config("dworldeval").d_model == 32
    assert load_profile("quick").model_config("dworldeval").d_model == 128
    assert smoke.model_config("copy-last") is None  # config_class = None: no options
    base, path = _smoke_text(), tmp_path / "p.toml"
    where = re.escape(str(path))
    path.write_text(base.replace("[models.dworldeval]", "[models.dworldevl]"))
    with pytest.raises(ConfigError, match=rf"{where} \[models.dworldevl\]: unknown world model 'dworldevl'. "
                                          r"Did you mean: dworldeval.*Registered: copy-last, ctrlworld, dworldeval, oracle, worldeval, worldgym"):
        load_profile("mine", path)
    path.write_text(base.replace("d_model = 32", "d_modle = 32"))
    with pytest.raises(ConfigError, match=rf"{where} \[models.dworldeval\]: unknown key 'd_modle'. "
                                          r"Did you mean: d_model\?"):
        load_profile("mine", path)
    path.write_text(base.replace("layers = 1", 'layers = "one"'))
    with pytest.raises(ConfigError, match=rf"{where} \[models.dworldeval\]: layers must be int, got 'one'"):
        load_profile("mine", path)
    path.write_text(base + "\n[models.copy-last]\nframes = 2\n")
    with pytest.raises(ConfigError, match=r"\[models.copy-last\]: world model 'copy-last' takes no options "
                                          r"\(its config_class is None\), got key\(s\) 'frames'"):
        load_profile("mine", path)
    path.write_text(base + "\n[models.copy-last]\n")
    assert load_profile("mine", path).model_config("copy-last") is None


def test_a_third_party_model_declares_its_own_config_class(tmp_path):
    from dataclasses import dataclass

    from harness.models import ADAPTERS
    from harness.world_model import Capabilities, WorldModel

    @dataclass(frozen=True)
    class Options:
        width: int = 4
        rate: float = 0.5
        tag: str = "a"
        sizes: tuple[int, ...] = ()
        verbose: bool = False

    class WithOptions(WorldModel):
        name = "with-options-test"
        config_class = Options

        def capabilities(self):
            return Capabilities()

        def start(self, batch):
            pass

        def step(self, actions):
            pass

    ADAPTERS.register(WithOptions.name, WithOptions)
    try:
        path = tmp_path / "p.toml"
        assert load_profile("smoke").model_config(WithOptions.name) == Options()  # no table: the defaults
        path.write_text(_smoke_text() + "\n[models.with-options-test]\nwidth = 8\nrate = 1\nsizes = [2, 3]\n"
                                        "verbose = true\n")
        assert load_profile("mine", path).model_config(WithOptions.name) == Options(8, 1.0, "a", (2, 3), True)
        path.write_text(_smoke_text() + "\n[models.with-options-test]\nwidht = 8\n")
        with pytest.raises(ConfigError, match=r"\[models.with-options-test\]: unknown key 'widht'. Did you mean: "
                                              r"width\? Known keys: width, rate, tag, sizes, verbose"):
            load_profile("mine", path)
        path.write_text(_smoke_text() + "\n[models.with-options-test]\nverbose = 1\n")
        with pytest.raises(ConfigError, match="verbose must be bool, got 1"):
            load_profile("mine", path)
    finally:
        ADAPTERS.unregister(WithOptions.name)

    @dataclass
    class Required:
        width: int

    with pytest.raises(TypeError, match="config_class must be None .* or a dataclass whose every field has a default"):
        type("NeedsWidth", (WorldModel,), {"name": "needs-width", "config_class": Required})
    with pytest.raises(TypeError, match="config_class must be None"):
        type("DictOptions", (WorldModel,), {"name": "dict-options", "config_class": dict})


def test_the_judge_imagined_cap_must_be_a_count():
    import dataclasses

    from harness.config import load_profile

    ev = load_profile("smoke").eval
    assert ev.judge_episodes_per_task == 0  # every episode, by default
    with pytest.raises(ConfigError, match=r"eval config: judge_episodes_per_task must be >= 0 \(0: every episode\)"):
        dataclasses.replace(ev, judge_episodes_per_task=-1)
