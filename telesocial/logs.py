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


#: A recurring problem is logged the first LOG_FIRST times, then every LOG_EVERY-th time.
LOG_FIRST = 5
LOG_EVERY = 100


def worth_logging(count: int) -> bool:
    """Whether the `count`-th occurrence of a problem is logged: a flood of bad input
    must not flood the log too, yet the first ones and a steady trickle are seen."""
    return count <= LOG_FIRST or count % LOG_EVERY == 0


class RateLimitedLog:
    """A logger for one recurring problem: counts it, logs as `worth_logging` says,
    and says in each line how many there were so far."""

    def __init__(self, logger: logging.Logger) -> None:
        self.logger = logger
        self.count = 0

    def __call__(self, level: int, msg: str, *args: object) -> None:
        self.count += 1
        if worth_logging(self.count):
            self.logger.log(level, msg + " (%d so far)", *args, self.count)
