"""The one way the project draws figures: matplotlib without a display (Agg), or a clear error saying
how to get it (matplotlib is the `plot` extra, not a dependency of flying)."""

from __future__ import annotations


class NoMatplotlib(ImportError):
    """matplotlib is not installed; the message says who needed it and how to install it."""


def pyplot(needed_by: str):
    """matplotlib.pyplot on the Agg backend; NoMatplotlib naming `needed_by` when it is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise NoMatplotlib(f"{needed_by} needs matplotlib: pip install 'blimp[plot]' (./scripts/run installs it)"
                           ) from None
    return plt
