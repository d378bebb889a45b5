"""Subcommands registered by this module (being written)."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register this module's subcommands (none yet)."""
    del sub
