"""Broker credentials and TLS from the [swarm] section, checked before anything connects.

Every problem is a ConfigError naming the config file, the key and the file at fault, in
one line; the password never appears in a message, a repr or a log.
"""

from __future__ import annotations

import ssl
import stat
from dataclasses import dataclass, field
from pathlib import Path

from companion.config import Config, SwarmConfig
from companion.errors import ConfigError, ConfigErrors

MAX_CREDENTIALS_BYTES = 4096


@dataclass(frozen=True)
class Credentials:
    """MQTT username and password (the password is left out of repr)."""

    username: str
    password: str = field(repr=False)


@dataclass(frozen=True)
class BrokerSettings:
    """Everything needed to connect: address, credentials and TLS context (None: plain TCP)."""

    host: str
    port: int
    credentials: Credentials
    tls: ssl.SSLContext | None


def load_credentials(path: str, config_file: str, key: str = "swarm.credentials_file") -> Credentials:
    """Read ``username:password`` (one line); refuse a file that group or others may read."""

    def err(message: str) -> ConfigErrors:
        return ConfigErrors([ConfigError(config_file, key, message)])

    if not path:
        raise err("is required in swarm mode (a file with one line username:password)")
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise err(f"cannot read {path}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise err(f"{path} is not a regular file")
    if st.st_mode & 0o077:
        raise err(f"{path} is readable by others (mode {stat.S_IMODE(st.st_mode):04o}); chmod 0600")
    if st.st_size > MAX_CREDENTIALS_BYTES:
        raise err(f"{path} is too large for one line username:password")
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise err(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise err(f"{path} is not UTF-8 text") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) != 1:
        raise err(f"{path}: expected one line username:password, found {len(lines)} lines")
    # The username may not contain ':'; the password may (split at the first one only).
    username, sep, password = lines[0].strip("\r").partition(":")
    if not sep or not username.strip() or not password:
        raise err(f"{path}: expected username:password with both parts non-empty")
    return Credentials(username.strip(), password)


def tls_context(s: SwarmConfig, config_file: str) -> ssl.SSLContext | None:
    """A verifying TLS client context (CA required, client certificate optional); None if tls off."""
    if not s.tls:
        return None
    if not s.ca_file:
        raise ConfigErrors([ConfigError(config_file, "swarm.ca_file", "is required when tls = true")])
    if bool(s.cert_file) != bool(s.key_file):
        key = "swarm.key_file" if s.cert_file else "swarm.cert_file"
        raise ConfigErrors([ConfigError(config_file, key, "cert_file and key_file go together")])
    try:
        ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=s.ca_file)
    except (OSError, ssl.SSLError) as exc:
        raise ConfigErrors([ConfigError(config_file, "swarm.ca_file",
                                        f"cannot load CA {s.ca_file}: {_why(exc)}")]) from None
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    if s.cert_file:
        key_mode = _mode(s.key_file)
        if key_mode is not None and key_mode & 0o077:
            raise ConfigErrors([ConfigError(
                config_file, "swarm.key_file",
                f"{s.key_file} is readable by others (mode {key_mode:04o}); chmod 0600")])
        try:
            ctx.load_cert_chain(s.cert_file, s.key_file)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigErrors([ConfigError(
                config_file, "swarm.cert_file",
                f"cannot load {s.cert_file} / {s.key_file}: {_why(exc)}")]) from None
    return ctx


def broker_settings(cfg: Config) -> BrokerSettings:
    """Check the [swarm] section's files and build the connection settings; ConfigErrors."""
    return swarm_settings(cfg.swarm, cfg.path)


def swarm_settings(s: SwarmConfig, config_file: str) -> BrokerSettings:
    """``broker_settings`` of a [swarm] section read on its own (``config_file`` for messages)."""
    creds = load_credentials(s.credentials_file, config_file)
    return BrokerSettings(s.broker_host, s.broker_port, creds, tls_context(s, config_file))


def _mode(path: str) -> int | None:
    try:
        return stat.S_IMODE(Path(path).stat().st_mode)
    except OSError:
        return None  # load_cert_chain reports it


def _why(exc: OSError | ssl.SSLError) -> str:
    if isinstance(exc, ssl.SSLError):
        return exc.reason or str(exc)
    return exc.strerror or str(exc)
