import pytest
import torch
from tensordict import TensorDict

from torchrl_coach import make_correction_buffer


def correction(i: int) -> TensorDict:
    return TensorDict(
        observation=torch.full((6,), float(i)), action=torch.zeros(4), feedback=torch.ones(4)
    )


def test_fifo_eviction_at_capacity():
    buffer = make_correction_buffer(5, batch_size=2)
    for i in range(12):
        buffer.add(correction(i))
        assert len(buffer) == min(i + 1, 5)
    kept = sorted(buffer[:]["observation"][:, 0].tolist())
    assert kept == [7.0, 8.0, 9.0, 10.0, 11.0]


def test_uniform_sampling():
    torch.manual_seed(0)
    buffer = make_correction_buffer(10, batch_size=10)
    for i in range(10):
        buffer.add(correction(i))
    counts = torch.zeros(10)
    draws = 2000
    for _ in range(draws):
        batch = buffer.sample()
        assert batch.batch_size == torch.Size([10])
        counts += torch.bincount(batch["observation"][:, 0].long(), minlength=10)
    expected = draws * 10 / 10
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 9 degrees of freedom: P(chi2 > 27.9) = 0.001
    assert chi2 < 27.9, counts


def test_capacity_smaller_than_batch_is_refused():
    with pytest.raises(ValueError, match="at least the sampling size"):
        make_correction_buffer(10, batch_size=20)
    with pytest.raises(ValueError, match="positive integer"):
        make_correction_buffer(0)


def test_memmap_buffer_survives_the_process(tmp_path):
    buffer = make_correction_buffer(8, batch_size=2, scratch_dir=tmp_path / "storage")
    for i in range(10):
        buffer.add(correction(i))
    buffer.dumps(tmp_path / "saved")
    restored = make_correction_buffer(8, batch_size=2, scratch_dir=tmp_path / "storage2")
    restored.loads(tmp_path / "saved")
    assert len(restored) == 8
    assert sorted(restored[:]["observation"][:, 0].tolist()) == sorted(
        buffer[:]["observation"][:, 0].tolist()
    )
    # FIFO continues where it stopped: the next entry evicts the oldest (2).
    restored.add(correction(10))
    assert 2.0 not in restored[:]["observation"][:, 0].tolist()
