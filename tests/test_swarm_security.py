"""Credentials and TLS settings: refused with one line naming the file; the password never shown."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import SwarmConfig
from companion.errors import ConfigErrors
from companion.swarm.security import Credentials, load_credentials, tls_context


def cred(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    p = tmp_path / "cred"
    p.write_text(text)
    p.chmod(mode)
    return p


def test_reads_username_and_password(tmp_path: Path) -> None:
    c = load_credentials(str(cred(tmp_path, "vehicle1:s3cr:et\n")), "c.toml")
    assert c == Credentials("vehicle1", "s3cr:et")
    assert "s3cr" not in repr(c)


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o660])
def test_refuses_a_file_others_may_read(tmp_path: Path, mode: int) -> None:
    p = cred(tmp_path, "vehicle1:hunter2\n", mode)
    with pytest.raises(ConfigErrors) as e:
        load_credentials(str(p), "c.toml")
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and f"{mode:04o}" in msg and "chmod 0600" in msg
    assert "hunter2" not in msg
    assert msg.startswith("c.toml: swarm.credentials_file: ")


@pytest.mark.parametrize("text", ["", "nocolon\n", ":pw\n", "user:\n", "a:b\nc:d\n"])
def test_refuses_a_malformed_file_without_showing_it(tmp_path: Path, text: str) -> None:
    with pytest.raises(ConfigErrors) as e:
        load_credentials(str(cred(tmp_path, text)), "c.toml")
    assert "\n" not in str(e.value)
    assert "pw" not in str(e.value).replace(str(tmp_path), "")


def test_missing_or_unset_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigErrors, match=r"cannot read .*nope"):
        load_credentials(str(tmp_path / "nope"), "c.toml")
    with pytest.raises(ConfigErrors, match="is required"):
        load_credentials("", "c.toml")


def test_tls_needs_a_ca_and_pairs_cert_with_key(tmp_path: Path) -> None:
    assert tls_context(SwarmConfig(tls=False), "c.toml") is None
    with pytest.raises(ConfigErrors, match=r"swarm\.ca_file: is required when tls = true"):
        tls_context(SwarmConfig(tls=True), "c.toml")
    with pytest.raises(ConfigErrors, match="cannot load CA"):
        tls_context(SwarmConfig(tls=True, ca_file=str(tmp_path / "none.pem")), "c.toml")
    bad = tmp_path / "bad.pem"
    bad.write_text("not a certificate")
    with pytest.raises(ConfigErrors, match="cannot load CA"):
        tls_context(SwarmConfig(tls=True, ca_file=str(bad)), "c.toml")
    with pytest.raises(ConfigErrors, match="cert_file and key_file go together"):
        tls_context(SwarmConfig(tls=True, ca_file=str(bad), cert_file="x.pem"), "c.toml")


def test_companion_run_refuses_a_readable_credentials_file_in_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    c = cred(tmp_path, "vehicle1:hunter2\n", 0o644)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"""
[origin]
lat_deg = -35.363261
lon_deg = 149.165230
alt_m = 584.0
[swarm]
enabled = true
ca_file = "{tmp_path / 'ca.crt'}"
credentials_file = "{c}"
[[vehicle]]
system_id = 1
link = "udpout:127.0.0.1:9"
goal = {{ east_m = 10.0, north_m = 0.0, up_m = 10.0 }}
""")
    r = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 78
    assert r.stderr.strip() == (f"{cfg}: swarm.credentials_file: {c} is readable by others "
                                "(mode 0644); chmod 0600")
    assert "hunter2" not in r.stderr + r.stdout
