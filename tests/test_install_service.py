"""scripts/install-service into a staging root: the venv runs, the unit verifies, exposure <= 2.0."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_systemd_unit import analyze

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "scripts" / "install-service"
UNINSTALL = REPO / "scripts" / "uninstall-service"
PREFIX = "/opt/companion"
UNIT = "etc/systemd/system/companion.service"
INSTALL_TIMEOUT_S = 600.0  # a venv with numpy, scipy and matplotlib from pip's cache
MY_CONFIG = "# the operator's own config\n"


def tree_state(d: Path) -> dict[str, float]:
    """Every file under ``d`` with its modification time (empty if ``d`` does not exist)."""
    return {str(p): p.stat().st_mtime for p in d.rglob("*")} if d.exists() else {}


@pytest.fixture(scope="module")
def build_before() -> dict[str, float]:
    """The checkout's build/ before install-service runs (an editable install may have made one)."""
    return tree_state(REPO / "build")


@pytest.fixture(scope="module")
def staged(tmp_path_factory: pytest.TempPathFactory, build_before: dict[str, float]) -> tuple[Path, str]:
    """The tree install-service stages (an operator's config already in place), and its output."""
    root = tmp_path_factory.mktemp("root")
    (root / "etc/companion").mkdir(parents=True)
    (root / "etc/companion/companion.toml").write_text(MY_CONFIG)
    r = subprocess.run([str(INSTALL), "--root", str(root), "--prefix", PREFIX, "--python",
                        sys.base_prefix + "/bin/python3"],
                       capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    return root, r.stdout


def with_host_units(root: Path) -> Path:
    """A copy of the staged tree with what every target system has: systemd's units, kill."""
    target = root.parent / (root.name + "-system")
    if not target.exists():
        shutil.copytree(root, target, symlinks=True)
        shutil.copytree("/usr/lib/systemd/system", target / "usr/lib/systemd/system", symlinks=True)
        (target / "bin").mkdir(exist_ok=True)
        shutil.copy2("/bin/kill", target / "bin" / "kill")
    return target


def test_staged_unit_runs_the_venv(staged: tuple[Path, str]) -> None:
    root, out = staged
    text = (root / UNIT).read_text()
    lines = text.splitlines()
    assert f"ExecStart={PREFIX}/bin/companion run --config /etc/companion/companion.toml" in lines
    assert f"ExecStartPre={PREFIX}/bin/companion check-config /etc/companion/companion.toml" in lines
    assert "RuntimeDirectory=companion" in lines and "RuntimeDirectoryMode=0700" in lines
    assert "/usr/bin/companion" not in text
    # Console scripts name the interpreter by its final path, not the staging one.
    assert (root / "opt/companion/bin/companion").read_text().splitlines()[0] == f"#!{PREFIX}/bin/python"
    assert str(root) not in (root / "opt/companion/bin/companion").read_text()
    assert (root / "usr/local/bin/companion").readlink() == Path(PREFIX) / "bin/companion"
    for f in ("etc/tmpfiles.d/companion.conf", "etc/sysusers.d/companion.conf",
              "usr/share/doc/companion/service.md"):
        assert (root / f).is_file(), f
    assert "systemctl enable --now companion" in out.splitlines()[-2]
    # The staged venv works: its own interpreter runs companion with every dependency.
    py = root / "opt/companion/bin/python"
    example = REPO / "config/companion.example.toml"
    r = subprocess.run([str(py), "-m", "companion", "check-config", str(example)],
                       capture_output=True, text=True, timeout=120, check=False)
    assert (r.returncode, r.stdout.strip()) == (0, "ok"), r.stderr
    r = subprocess.run([str(py), "-c", "import aiohttp, prometheus_client, companion.status.web"],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr


def test_the_checkout_is_left_clean(staged: tuple[Path, str], build_before: dict[str, float]) -> None:
    assert tree_state(REPO / "build") == build_before  # the wheel is built from a copy


def test_existing_config_is_kept(staged: tuple[Path, str]) -> None:
    root, _ = staged
    assert (root / "etc/companion/companion.toml").read_text() == MY_CONFIG


def test_staged_unit_verifies(staged: tuple[Path, str]) -> None:
    target = with_host_units(staged[0])
    r = subprocess.run([analyze(), "verify", f"--root={target}", f"/{UNIT}"],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0 and not (r.stdout + r.stderr).strip(), r.stdout + r.stderr


def test_staged_unit_exposure_at_most_2(staged: tuple[Path, str]) -> None:
    target = with_host_units(staged[0])
    r = subprocess.run([analyze(), "security", "--offline=true", f"--root={target}", "companion.service"],
                       capture_output=True, text=True, timeout=120, check=False)
    m = re.search(r"Overall exposure level for companion.service: ([0-9.]+)", r.stdout)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 2.0


def test_new_config_from_the_example_and_uninstall_keeps_it(tmp_path: Path,
                                                            staged: tuple[Path, str]) -> None:
    # A second staging tree without a config, made by copying the first (no second venv build).
    root = tmp_path / "root"
    shutil.copytree(staged[0], root, symlinks=True)
    (root / "etc/companion/companion.toml").unlink()
    r = subprocess.run([str(INSTALL), "--root", str(root), "--prefix", PREFIX, "--python",
                        sys.base_prefix + "/bin/python3"],
                       capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S, check=False)
    assert r.returncode == 0, r.stderr
    cfg = root / "etc/companion/companion.toml"
    assert cfg.read_text() == (REPO / "config/companion.example.toml").read_text()
    assert cfg.stat().st_mode & 0o777 == 0o640
    r = subprocess.run([str(UNINSTALL), "--root", str(root), "--prefix", PREFIX],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    assert not (root / UNIT).exists() and not (root / "opt/companion").exists()
    assert not (root / "usr/local/bin/companion").is_symlink()
    assert cfg.is_file()
    r = subprocess.run([str(UNINSTALL), "--root", str(root), "--prefix", PREFIX, "--purge"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0 and not (root / "etc/companion").exists(), r.stderr


def test_bad_arguments_are_one_line(tmp_path: Path) -> None:
    r = subprocess.run([str(INSTALL), "--root", str(tmp_path), "--prefix", "relative"],
                       capture_output=True, text=True, timeout=10, check=False)
    assert r.returncode == 2
    assert r.stderr.strip() == "install-service: --prefix must be an absolute path, got relative"
