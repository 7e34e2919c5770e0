"""MAVLink signing keys from files (``signing_key_file``): checked once at start, never logged."""

from __future__ import annotations

import hashlib
import stat
from pathlib import Path

from companion.errors import ConfigError, ConfigErrors

SIGNING_KEY_BYTES = 32


def load_signing_key(path: str, file: str, key_name: str) -> bytes:
    """Read a signing key: mode 0600 or stricter; 32 raw bytes, 64 hex digits or a passphrase."""
    p = Path(path)
    try:
        st = p.stat()
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigErrors([ConfigError(file, key_name, f"cannot read key file: {exc.strerror}")]) \
            from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigErrors([ConfigError(
            file, key_name,
            f"key file {path} is readable by others (mode {stat.S_IMODE(st.st_mode):04o}); "
            "chmod 0600")])
    if len(raw) == SIGNING_KEY_BYTES:
        return raw
    text = raw.decode("utf-8", "replace").strip()
    if len(text) == 2 * SIGNING_KEY_BYTES and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    if not text:
        raise ConfigErrors([ConfigError(file, key_name, "key file is empty")])
    # MAVProxy's "signing setup PASSPHRASE": the key is SHA-256 of the passphrase.
    return hashlib.sha256(text.encode()).digest()
