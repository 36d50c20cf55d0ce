"""`TelesocialError`: the root every project exception derives from.

Defined in schemas/errors.py (the package that imports nothing of the project,
so that all of them can derive from it) and named here, where a caller of the
runtime looks for it.
"""

from __future__ import annotations

from schemas.errors import TelesocialError

__all__ = ["TelesocialError"]
