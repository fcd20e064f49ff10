"""A wheel built with `pip wheel .`, installed non-editable into a fresh venv, finds its config and launch files
(share/objdepth_ros, through objdepth_ros.resources) and runs its console scripts, from outside the source tree.

The fresh venv gets the dependencies (torch, rclpy wheels, ...) of the test's own environment through a .pth
line instead of downloading them again; objdepth_ros itself comes only from the wheel (the editable install's
finder is not loaded: .pth files of a directory named in another .pth are not processed).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy, so the build leaves no build/ folder in the checkout
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".*", "build", "runs", "bags", "docs", "experiments",
                                                             "*.egg-info", "__pycache__"))
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp / "dist"),
          str(src)], cwd=tmp)
    (wheel,) = (tmp / "dist").glob("objdepth_ros-*.whl")
    env_dir = tmp / "fresh"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip())
    (purelib / "_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "-q",
          str(wheel)], cwd=tmp)
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    return wheel, env_dir, python, env, tmp


def test_the_wheel_holds_config_launch_and_package_xml_as_data(installed):
    wheel = installed[0]
    names = zipfile.ZipFile(wheel).namelist()
    data = [n.split(".data/data/", 1)[1] for n in names if ".data/data/" in n]
    for want in ("share/objdepth_ros/package.xml", "share/objdepth_ros/config/objdepth_node.yaml",
                 "share/objdepth_ros/config/model_lite.yaml", "share/objdepth_ros/launch/objdepth.launch.py",
                 "share/ament_index/resource_index/packages/objdepth_ros"):
        assert want in data, (want, data)


def test_a_non_editable_install_finds_its_share_files_and_runs_its_commands(installed):
    _, env_dir, python, env, tmp = installed
    code = ("import objdepth_ros, objdepth_ros.resources as r; print(objdepth_ros.__file__); print(r.share_dir()); "
            "print(r.config_file('objdepth_node.yaml')); print(r.share_file('launch/objdepth.launch.py'))")
    module, share, params, launch = _run([str(python), "-c", code], cwd=tmp, env=env).split()
    assert Path(module).is_relative_to(env_dir) and not Path(module).is_relative_to(ROOT)
    assert Path(share) == env_dir / "share" / "objdepth_ros"
    assert Path(params).read_text() == (ROOT / "config" / "objdepth_node.yaml").read_text()
    assert Path(launch).is_file()
    out = _run([str(env_dir / "bin" / "objdepth"), "share", "config/objdepth_node.yaml"], cwd=tmp, env=env)
    assert Path(out.strip()) == Path(params)
    help_text = _run([str(env_dir / "bin" / "objdepth_node"), "--help"], cwd=tmp, env=env)
    assert "-r image:=/camera/image_raw" in help_text and "perception.score_threshold (-1.0) [live]" in help_text
    assert help_text == _run([str(env_dir / "bin" / "objdepth_lifecycle_node"), "--help"], cwd=tmp, env=env)
    # the installed params file loads as the node's parameters
    check = "from objdepth_ros.ros.params import read_params_file as r, defaults as d; import sys; " \
            f"sys.exit(r({params!r}) != d())"
    _run([str(python), "-c", check], cwd=tmp, env=env)
