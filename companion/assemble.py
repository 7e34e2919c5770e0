"""`companion run`: the one place that puts the running service together.

The core (companion.daemon: links, fleet, planner, missions, swarm node) is built with the
re-tasking commands (companion.mission.commands, bound to the core's RetaskPort, for the MQTT
command topics) and the status surfaces (companion.status.service: control socket, live map,
metrics, on the core's read-only views). Only this module imports all of them; the imports
below it run one way (docs/architecture.md).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import sys
from collections.abc import Mapping

from companion.config import Config, load_config
from companion.control import Handler
from companion.daemon import Daemon
from companion.errors import LinkError
from companion.logsetup import setup_logging
from companion.mission.commands import retask_handlers
from companion.ports import RetaskPort
from companion.sdnotify import Notifier
from companion.status.service import StatusService

log = logging.getLogger("companion.daemon")


def build_daemon(cfg: Config, *, notifier: Notifier | None = None,
                 env: Mapping[str, str] | None = None) -> Daemon:
    """The service on ``cfg``: the core, its commands and its status surfaces, not yet running."""

    def commands(port: RetaskPort) -> Mapping[str, Handler]:
        return retask_handlers(port)

    def surfaces(d: Daemon) -> StatusService:
        return StatusService(d, d.now, retask_handlers(d), env)

    return Daemon(cfg, notifier=notifier, commands=commands, surfaces=surfaces)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    p.add_argument("--config", "-c", required=True, help="config file (TOML)")
    p.add_argument("--log-level", default=os.environ.get("COMPANION_LOG_LEVEL", "info"),
                   choices=["debug", "info", "warning", "error"], help="default: info")


def main(args: argparse.Namespace) -> int:
    """Load the config (ConfigErrors propagate: exit 78) and run until SIGTERM; 0 on a clean stop."""
    setup_logging(args.log_level)
    cfg = load_config(args.config)
    try:
        return asyncio.run(_amain(cfg))
    except LinkError:
        raise
    except KeyboardInterrupt:  # pragma: no cover - signal handler normally wins
        return 0


async def _amain(cfg: Config) -> int:
    daemon = build_daemon(cfg)
    code = await daemon.run()
    log.info("stopped: %s", daemon.status_line())
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    return code
