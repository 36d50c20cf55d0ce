"""Logging set-up shared by every service and CLI command."""

from __future__ import annotations

import logging
import os

LOG_LEVEL_ENV = "TELESOCIAL_LOG"


def setup_logging(level: str | None = None) -> None:
    """Plain lines on stderr; the launcher prefixes them with the service name."""
    chosen = (level or os.environ.get(LOG_LEVEL_ENV, "INFO")).upper()
    logging.basicConfig(
        level=getattr(logging, chosen, logging.INFO),
        format="%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
