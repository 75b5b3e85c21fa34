"""Where the shared data is found (pip_kinematics.core.paths)."""
import subprocess

from pip_kinematics.core import paths


def test_env_variable_wins(monkeypatch, tmp_path):
    monkeypatch.setenv("PIP_SHARED_DIR", str(tmp_path))
    assert paths.shared_dir() == tmp_path
    monkeypatch.setenv("PIP_MOCAP_DIR", str(tmp_path / "m"))
    assert paths.mocap_dir() == tmp_path / "m"


def test_a_clone_of_a_local_repository_finds_the_shared_folder_beside_its_origin(tmp_path):
    origin = tmp_path / "work" / "main"
    (tmp_path / "work" / "shared" / "data").mkdir(parents=True)
    origin.mkdir()
    subprocess.run(["git", "init", "-q", str(origin)], check=True)
    subprocess.run(["git", "-C", str(origin), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q",
                    "--allow-empty", "-m", "x"], check=True)
    clone = tmp_path / "elsewhere" / "ci-check"
    subprocess.run(["git", "clone", "-q", str(origin), str(clone)], check=True)
    assert paths._origin_sibling(clone) == (tmp_path / "work" / "shared").resolve()
    assert paths._origin_sibling(origin) is None                      # no origin remote
    assert paths._origin_sibling(tmp_path) is None                    # not a repository
