"""Placeholder: `companion simulate` (not built yet)."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    p.add_argument("rest", nargs="*")


def main(args: argparse.Namespace) -> int:
    """Not available yet."""
    print("companion simulate: not available in this build", file=sys.stderr)
    return 1
