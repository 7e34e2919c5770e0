"""Logging of the daemon's process: one line per event, the journal's level prefixes under systemd."""

from __future__ import annotations

import logging
import os
import sys
from typing import ClassVar


def setup_logging(level: str, env: dict[str, str] | None = None) -> None:
    """One line per event; under systemd (JOURNAL_STREAM) no timestamps, syslog level prefixes."""
    e = os.environ if env is None else env
    journal = bool(e.get("JOURNAL_STREAM"))
    handler = logging.StreamHandler(sys.stderr)
    if journal:
        handler.setFormatter(_JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(
            logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


class _JournalFormatter(logging.Formatter):
    """Prefix ``<N>`` (sd-daemon(3) syslog levels) so journald keeps the level."""

    _levels: ClassVar[dict[int, int]] = {
        logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2,
    }

    def format(self, record: logging.LogRecord) -> str:
        return f"<{self._levels.get(record.levelno, 6)}>{super().format(record)}"
