"""``harness doctor``: every registered platform is exercised (reset + render), failures name the fix."""

import pytest

from harness.cli import main
from harness.envs import ENV_BACKENDS
from harness.envs.metaworld_backend import MetaWorldBackend


class _BrokenRenderer(MetaWorldBackend):
    """A platform that imports and resets but cannot render (e.g. a missing GL driver)."""

    name = "broken-gl"
    enable_command = "apt-get install libegl1  (example)"

    def render(self, views):
        raise RuntimeError("failed to create an EGL context")


@pytest.fixture
def broken_platform():
    ENV_BACKENDS.register(_BrokenRenderer.name, _BrokenRenderer)
    yield _BrokenRenderer.name
    ENV_BACKENDS.unregister(_BrokenRenderer.name)


def test_doctor_reports_the_default_platform_usable(capsys):
    assert main(["doctor", "metaworld"]) == 0
    out = capsys.readouterr().out
    assert "[OK  ] platform  metaworld" in out and "metaworld 3.1.1" in out and "reset + render" in out
    assert "accelerator" in out and "lpips" in out


def test_doctor_names_a_broken_platform_and_its_fix(capsys, broken_platform):
    assert main(["doctor"]) == 1
    out = capsys.readouterr().out
    assert "[OK  ] platform  metaworld" in out
    assert "[FAIL] platform  broken-gl    RuntimeError: failed to create an EGL context" in out
    assert "to enable: apt-get install libegl1  (example)" in out


def test_doctor_says_which_lpips_backbone_the_tables_will_name(tmp_path, monkeypatch):
    import metrics
    from harness.doctor import check_lpips

    ok = check_lpips()  # the session's pretrained trunk (conftest shares the converted copy)
    assert ok.status == "ok" and "lpips[alex]" in ok.detail and "0.7219 / 0.1376" in ok.detail
    # no hub file, no converted trunk, no fetch: the random trunk, said so, with the command that fixes it
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv(metrics.lpips_trunk.TRUNK_DIR_ENV, str(tmp_path / "lpips"))
    monkeypatch.setenv(metrics.lpips_model.NO_FETCH_ENV, "1")
    metrics.clear_cache()
    try:
        missing = check_lpips()
    finally:
        metrics.clear_cache()
    assert missing.status == "warn" and "lpips[alex-random]" in missing.detail and "harness lpips" in missing.fix
    assert "HARNESS_LPIPS_NO_FETCH is set" in missing.detail


def test_doctor_unknown_platform_suggests_names(capsys):
    assert main(["doctor", "metaworl"]) == 1
    assert "Did you mean: metaworld" in capsys.readouterr().out


def test_an_uninstalled_optional_platform_is_a_warning_with_its_command(monkeypatch):
    """Not installed is not broken: a warning naming the enabling command, and exit status 0."""
    from harness.doctor import check_platform
    from harness.envs import ENV_BACKENDS
    from harness.envs.maniskill_backend import ManiSkillBackend
    from harness.errors import PlatformUnavailable

    def not_installed():
        raise PlatformUnavailable("maniskill: ManiSkill 3 is not installed in this environment")

    monkeypatch.setattr("harness.envs.maniskill_backend._import_maniskill", not_installed)
    check = check_platform("maniskill")
    assert ENV_BACKENDS.get("maniskill") is ManiSkillBackend
    assert check.status == "warn" and "not installed" in check.detail and check.fix == ManiSkillBackend.enable_command
