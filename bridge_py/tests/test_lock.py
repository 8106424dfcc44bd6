"""The worker environment against bridge_py/requirements.lock (what scripts/setup.sh installs)."""

from fomo_bridge import lock


def test_the_installed_environment_is_the_lock() -> None:
    pins = lock.locked()
    assert len(pins) > 50 and pins["mujoco"] == "3.2.3" and pins["robosuite"] == "1.4.1"
    assert lock.drift() == []


def test_a_different_version_or_a_missing_package_is_named(tmp_path) -> None:
    f = tmp_path / "requirements.lock"
    f.write_text("mujoco==3.3.7 \\\n    --hash=sha256:00\nnot-a-real-package-xyz==1.0 \\\n    --hash=sha256:00\n")
    assert lock.drift(str(f)) == [
        "mujoco: locked 3.3.7, installed 3.2.3",
        "not-a-real-package-xyz: locked 1.0, not installed",
    ]
    assert lock.drift(str(tmp_path / "none.lock"))[0].startswith("no lock file")
