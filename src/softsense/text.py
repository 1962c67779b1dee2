"""Messages for one line of stderr. Like `softsense.parallel`, this module imports nothing of
softsense, so any layer may use it."""

from __future__ import annotations


def one_line(err: BaseException, limit: int | None = None) -> str:
    """``err``'s message on one line (PyTorch's and Zarr's run over several), or its type name
    when it has none; cut to at most ``limit`` characters (ending in ``...``) when given."""
    text = " ".join(str(err).split()) or type(err).__name__
    if limit is None or len(text) <= limit:
        return text
    return text[: limit - 3] + "..."
