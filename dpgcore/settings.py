"""Course-wide settings read from the environment.

``DPGCORE_SCALE`` (default 1) multiplies the labs' budgets (steps, seeds), so a
student with time to spare can run the full curves with the same notebook.
"""

import os

__all__ = ["scale", "scaled"]


def scale() -> float:
    """The value of ``DPGCORE_SCALE``: a positive number, 1 when unset."""
    raw = os.environ.get("DPGCORE_SCALE", "1")
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"DPGCORE_SCALE must be a positive number, got {raw!r}; unset it for the default 1") from None
    if not value > 0:
        raise ValueError(f"DPGCORE_SCALE must be a positive number, got {raw!r}; unset it for the default 1")
    return value


def scaled(budget: int, minimum: int = 1) -> int:
    """``budget`` times :func:`scale`, rounded, at least ``minimum``."""
    return max(minimum, int(round(budget * scale())))
