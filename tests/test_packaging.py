"""The wheel works outside the source tree: DBC as package data, netsusp_nodes, one version.

Builds the wheel, installs it (without dependencies) into a fresh virtual environment
whose only other packages are this environment's third-party ones (a .pth line, which
does not activate the source tree's editable finder), and runs the console scripts from
a folder outside the repository.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from netsusp_core import __version__

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w",
                    str(tmp / "dist"), str(ROOT)], check=True, capture_output=True, timeout=600)
    (wheel,) = (tmp / "dist").glob("netsusp-*.whl")
    assert wheel.name.startswith(f"netsusp-{__version__}-")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
                    str(wheel)], check=True, capture_output=True, timeout=300)
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                           "['purelib'])"], check=True, capture_output=True, text=True).stdout
    Path(site.strip(), "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv


def _run(venv: Path, *cmd: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(venv / "bin" / cmd[0]), *cmd[1:]], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_the_installed_wheel_runs_from_outside_the_tree(installed: Path, tmp_path: Path) -> None:
    where = _run(installed, "python", "-c", "import netsusp_core, netsusp_nodes, netsusp_dbc; "
                 "from netsusp_core.protocol import Codec; c = Codec(); "
                 "print(netsusp_core.__file__, netsusp_nodes.__file__, netsusp_dbc.path(), "
                 "len(c.spec.messages))", cwd=tmp_path)
    assert where.returncode == 0, where.stderr
    core, nodes, dbc, messages = where.stdout.split()
    for path in (core, nodes, dbc):
        assert str(installed) in path and str(ROOT) not in path, path
    assert messages == "17"
    # No generic top-level "nodes" module is installed.
    assert _run(installed, "python", "-c", "import nodes", cwd=tmp_path).returncode == 1
    tables = _run(installed, "netsusp", "tables", "--seeds", "2", cwd=tmp_path)
    assert tables.returncode == 0, tables.stderr
    assert (tmp_path / "results" / "tables.json").exists() and "Table 4" in tables.stdout
    help_text = _run(installed, "netsusp-run", "--help", cwd=tmp_path)
    assert help_text.returncode == 0 and "usage: netsusp-run" in help_text.stdout
    for script in ("netsusp", "netsusp-run", "netsusp-plant", "netsusp-sensor",
                   "netsusp-controller", "netsusp-injector"):
        version = _run(installed, script, "--version", cwd=tmp_path)
        assert version.stdout.strip() == f"netsusp {__version__}", (script, version.stderr)
