"""The safety limiter: the only path to the base (see limiter.py)."""

from services.safety.config import SafetyConfig
from services.safety.limiter import SafetyLimiter

__all__ = ["SafetyConfig", "SafetyLimiter"]
