"""``python -m softsense.bench.taichi_peer``: the peer's smoke run (see `smoke`)."""

from .smoke import main

main()
