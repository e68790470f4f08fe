"""One corrections buffer per run for ``R`` runs, stored as stacked tensors."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict

from torchrl_coach import settings
from torchrl_coach.data.buffer import CORRECTION_KEYS


class StackedCorrectionBuffer:
    """One corrections buffer per run, stored as ``(R, K, ...)`` tensors.

    Each run's buffer behaves as the single run's
    :func:`~torchrl_coach.data.buffer.make_correction_buffer`: first in, first out
    (a write cursor per run), and mini-batches drawn uniformly with
    replacement with ``torch.randint(0, len, (batch_size,))``, the call
    TorchRL's ``RandomSampler`` makes. Run ``r`` draws from ``generators[r]``;
    given the global RNG state the single run has when it starts training,
    it samples exactly the same indices.

    Args:
        num_runs: ``R``.
        capacity: ``K`` per run.
        batch_size: mini-batch size per run.
        generators: one per run (default: fresh, seeded by PyTorch).
        keys: what each entry holds (default: a correction's ``s, a, h``; HG-DAgger's
            data set keeps ``("observation", "action")``).
    """

    def __init__(
        self,
        num_runs: int,
        capacity: int,
        *,
        batch_size: int = 20,
        generators: Sequence[torch.Generator] | None = None,
        keys: Sequence[str] = CORRECTION_KEYS,
    ) -> None:
        settings.buffer_size(capacity, settings.batch_size(batch_size), "capacity")
        if generators is None:
            generators = [torch.Generator() for _ in range(num_runs)]
            for g in generators:
                g.seed()
        if len(generators) != num_runs:
            raise ValueError(f"{len(generators)} generators for {num_runs} runs.")
        self.num_runs, self.capacity, self.batch_size = num_runs, capacity, batch_size
        self.generators = list(generators)
        self.keys = tuple(keys)
        # Plain tensors, (R, K, ...) per key, allocated at the first write, rather than
        # TorchRL storages: the runs are corrected at different steps, so each needs its
        # own write cursor, which a storage with ndim > 1 does not keep (one cursor for
        # the leading dims); one TorchRL buffer per run (as ReplayBufferEnsemble holds
        # them) cost 5.56 against 0.26 ms per step of 16 runs, one add and one sample
        # each (benchmarks/bench_stacked_buffer.py, 5 repetitions, 21.7x), against a
        # bare env step of the 16 runs of about 18 ms.
        self.storage: dict[str, torch.Tensor] | None = None
        self._len = [0] * num_runs
        self._cursor = [0] * num_runs

    def lengths(self) -> torch.Tensor:
        """Corrections held by each run, ``(R,)``."""
        return torch.tensor(self._len)

    def add(self, runs: torch.Tensor, data: Mapping[str, torch.Tensor]) -> None:
        """Appends ``data[key][i]`` to the buffer of run ``runs[i]`` (for each of ``keys``)."""
        runs_list = runs.tolist()
        if not runs_list:
            return
        if self.storage is None:
            self.storage = {
                k: torch.zeros(
                    self.num_runs, self.capacity, *data[k].shape[1:], dtype=data[k].dtype
                )
                for k in self.keys
            }
        slots = torch.tensor([self._cursor[r] for r in runs_list])
        for k, v in self.storage.items():
            v[runs, slots] = data[k]
        for r in runs_list:
            self._cursor[r] = (self._cursor[r] + 1) % self.capacity
            self._len[r] = min(self._len[r] + 1, self.capacity)

    def sample(self, runs: torch.Tensor) -> dict[str, torch.Tensor]:
        """A mini-batch per run of ``runs``: tensors shaped ``(len(runs), batch_size, ...)``."""
        runs_list = runs.tolist()
        if any(self._len[r] == 0 for r in runs_list):
            raise RuntimeError("cannot sample from an empty corrections buffer.")
        index = torch.stack(
            [
                torch.randint(0, self._len[r], (self.batch_size,), generator=self.generators[r])
                for r in runs_list
            ]
        )
        runs = runs.unsqueeze(-1)
        return {k: v[runs, index] for k, v in self.storage.items()}

    def run_contents(self, run: int) -> TensorDict | None:
        """Run ``run``'s corrections in storage order (as ``buffer[:]`` of a single run)."""
        if self.storage is None or self._len[run] == 0:
            return None
        n = self._len[run]
        return TensorDict({k: v[run, :n].clone() for k, v in self.storage.items()}, batch_size=[n])

    def state_dict(self) -> dict[str, Any]:
        return {
            "storage": self.storage,
            "len": list(self._len),
            "cursor": list(self._cursor),
            "generators": [g.get_state() for g in self.generators],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s buffers, grown to this buffer's capacity if need be.

        A larger capacity is accepted where no run's buffer is full, so none has dropped an
        entry: HG-DAgger's data set, whose capacity is the training's length, then grows
        when a resumed run trains for longer.
        """
        storage = state["storage"]
        saved = None if storage is None else next(iter(storage.values())).shape[1]
        if saved is not None and saved != self.capacity:
            if saved > self.capacity or max(state["len"]) >= saved:
                raise ValueError(
                    f"the saved buffers hold up to {saved} entries per run, this one "
                    f"{self.capacity}: a buffer can only grow, and only where none is full."
                )
            storage = {
                k: torch.cat([v, v.new_zeros(v.shape[0], self.capacity - saved, *v.shape[2:])], 1)
                for k, v in storage.items()
            }
        self.storage = storage
        self._len, self._cursor = list(state["len"]), list(state["cursor"])
        for g, s in zip(self.generators, state["generators"], strict=True):
            g.set_state(s)


def sampling_generator(seed: int, build: Any = None) -> torch.Generator:
    """A generator in the state the global RNG has once a single run is built.

    ``build`` (called after ``torch.manual_seed(seed)``) must draw what the
    single run draws before training: its networks' initialisation.
    """
    torch.manual_seed(seed)
    if build is not None:
        build()
    g = torch.Generator()
    g.set_state(torch.get_rng_state())
    return g
