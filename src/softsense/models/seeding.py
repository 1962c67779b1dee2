"""Explicit randomness for code that can only draw from torch's global generator.

softsense passes `torch.Generator` objects to every random draw it makes (minibatch orders,
read noise, the selection layer's samples, the VAE's latent samples). One kind of draw takes
no generator: the initialisers of `torch.nn` modules (``nn.Linear``, ``nn.LSTM``, ...), which
draw from torch's global CPU generator when a module is built. `drawing_from` runs such code
as if it drew from a given generator: the global state is forked, set to the generator's, and
on exit the generator takes the state the code left and the global state is restored. So a
network built inside it reads no global state and leaves none behind, and building it with a
generator seeded with s gives exactly the weights of ``torch.manual_seed(s)`` followed by the
same build (a `torch.Generator` seeded with s yields the global generator's stream for s).

Why a fork rather than re-initialising every parameter from a generator: the fork needs no
knowledge of each layer's initialiser (nn.Linear's Kaiming-uniform with its bias bound,
nn.LSTM's uniform, any user layer), so the weights stay torch's and bit-identical to before.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def drawing_from(generator: torch.Generator) -> Iterator[torch.Generator]:
    """Context in which torch's global CPU generator continues ``generator``'s stream.

    Args:
        generator: a CPU `torch.Generator`; on exit it has advanced by every number drawn
            inside (``with drawing_from(g): net = Net()`` then ``torch.rand(3, generator=g)``
            is the stream of ``torch.manual_seed(s); net = Net(); torch.rand(3)``).

    Yields ``generator``. The global CPU state is restored on exit (CUDA generators are not
    touched: softsense builds its networks on the CPU).
    """
    if generator.device.type != "cpu":
        raise ValueError(f"drawing_from needs a CPU torch.Generator, got one on {generator.device}")
    with torch.random.fork_rng(devices=[]):
        torch.set_rng_state(generator.get_state())
        try:
            yield generator
        finally:
            generator.set_state(torch.get_rng_state())


def seeded(seed: int) -> torch.Generator:
    """A fresh CPU `torch.Generator` seeded with ``seed`` (the stream of
    ``torch.manual_seed(seed)``)."""
    return torch.Generator().manual_seed(int(seed))
