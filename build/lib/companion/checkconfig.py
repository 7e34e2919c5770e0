"""`companion check-config FILE`: prints ok and exits 0, or one line per error and exits 78."""

from __future__ import annotations

import argparse

from companion.config import load_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    p.add_argument("file", help="config file (TOML)")


def main(args: argparse.Namespace) -> int:
    """Validate the file; ConfigErrors propagate to the CLI, which prints them and exits 78."""
    load_config(args.file)
    print("ok")
    return 0
