"""Where the installed package's data files are: `share/objdepth_ros/` (config/, launch/, package.xml).

setup.py installs them as data_files. Under colcon (or any ament prefix) `ament_index_python` finds the
share folder through AMENT_PREFIX_PATH; a pip install has no ament index in the environment, but pip puts
the same files under `<prefix>/share/objdepth_ros` of the environment it installs into (sys.prefix, or the
user base for `pip install --user`); a source checkout that is not installed has them in place, found through
the distribution's recorded source location (PEP 610 direct_url.json of an editable install). No path is
derived from this module's own location, so a non-editable install never looks into a source tree.
"""

from __future__ import annotations

import json
import site
import sys
import sysconfig
from importlib import metadata
from pathlib import Path
from urllib.parse import unquote, urlparse

PACKAGE = "objdepth_ros"
MARKER = "package.xml"


class ResourceError(FileNotFoundError):
    """The share folder or a file in it cannot be found."""


def _ament_share() -> Path | None:
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, LookupError, ValueError, KeyError, OSError):  # no AMENT_PREFIX_PATH, or not there
        return None


def _prefix_shares() -> list[Path]:
    prefixes = [sys.prefix, sysconfig.get_paths().get("data", sys.prefix), getattr(site, "USER_BASE", None) or ""]
    return [Path(p) / "share" / PACKAGE for p in dict.fromkeys(prefixes) if p]


def _editable_source() -> Path | None:
    """The source folder of an editable (pip install -e) install, from its direct_url.json."""
    for dist in metadata.distributions(name=PACKAGE):  # a source tree's own egg-info may come first: skip it
        text = dist.read_text("direct_url.json")
        if not text:
            continue
        info = json.loads(text)
        url = urlparse(info.get("url", ""))
        if info.get("dir_info", {}).get("editable") and url.scheme == "file":
            return Path(unquote(url.path))
    return None


def share_candidates() -> list[Path]:
    """Where the share folder is looked for, in order."""
    out = [p for p in (_ament_share(),) if p is not None] + _prefix_shares()
    source = _editable_source()
    if source is not None:
        out.append(source)
    return out


def share_dir() -> Path:
    """The installed package's share folder (the first candidate that holds package.xml)."""
    tried = share_candidates()
    for path in tried:
        if (path / MARKER).is_file():
            return path
    raise ResourceError(f"the {PACKAGE} share folder was not found (looked in {', '.join(map(str, tried))}); "
                        "install the package (pip install . or colcon build) or source its workspace")


def share_file(relative: str | Path) -> Path:
    """A file under the share folder, e.g. share_file('config/objdepth_node.yaml')."""
    path = share_dir() / relative
    if not path.is_file():
        raise ResourceError(f"{path} does not exist (files under {path.parent}: "
                            f"{sorted(p.name for p in path.parent.glob('*')) if path.parent.is_dir() else 'none'})")
    return path


def config_file(name: str) -> Path:
    """An installed config file by name, e.g. config_file('objdepth_node.yaml')."""
    return share_file(Path("config") / name)
