"""The numba union-find labels the same communication groups as the reference."""

from __future__ import annotations

import numpy as np
import pytest

from biosteer.neighbours import groups_kernels as gr
from biosteer.neighbours.graph import communication_groups


def slot_labels(used: np.ndarray, rng: np.random.Generator, nblock: int = 1
                ) -> tuple[np.ndarray, int]:
    """Labels from ``used`` (agent order, last column the optional extra) handed to the
    kernel in a random slot order, as the large engine keeps its agents."""
    n = used.shape[0]
    ids = rng.permutation(n).astype(np.int32)
    slot_of = np.empty(n, dtype=np.int64)
    slot_of[ids] = np.arange(n)
    as_slots = np.where(used >= 0, slot_of[np.maximum(used, 0)], -1)[ids]
    group = np.empty(n, dtype=np.int64)
    count = gr.label_groups(as_slots[:, :-1].astype(np.int32),
                            as_slots[:, -1].astype(np.int32), ids, group, nblock)
    return group, int(count)


@pytest.mark.parametrize("n, k, pad", [(2, 1, 0.0), (50, 1, 0.5), (500, 2, 0.3),
                                       (3000, 3, 0.6), (20_000, 1, 0.0)])
def test_union_find_matches_the_reference(n: int, k: int, pad: float) -> None:
    rng = np.random.default_rng(n + k)
    # padding (-1) and local edges only, so that there are many groups
    used = (np.arange(n)[:, None] + rng.integers(-3, 4, (n, k + 1))) % n
    used[rng.random((n, k + 1)) < pad] = -1
    ref = communication_groups(used)
    # blocks of slots joined in parallel (a random slot order: most edges cross blocks)
    for nblock in (1, 2, 7):
        group, count = slot_labels(used, np.random.default_rng(nblock), nblock)
        np.testing.assert_array_equal(group, ref)
        assert count == ref.max() + 1


def test_blocks_of_a_spatial_slot_order() -> None:
    # slots in space order, as after a re-sort: few edges leave a block
    rng = np.random.default_rng(3)
    n, k = 30_000, 3
    used = np.clip(np.arange(n)[:, None] + rng.integers(-40, 41, (n, k + 1)), 0, n - 1)
    used[rng.random((n, k + 1)) < 0.45] = -1
    ref = communication_groups(used)
    assert ref.max() > 10  # many groups, some across block boundaries
    for nblock in (1, 2, 4, 64):
        group = np.empty(n, dtype=np.int64)
        count = gr.label_groups(used[:, :-1], used[:, -1].copy(), np.arange(n), group, nblock)
        np.testing.assert_array_equal(group, ref)
        assert count == ref.max() + 1


def test_without_the_extra_column() -> None:
    used = np.array([[1], [0], [3], [2], [4]])
    group = np.empty(5, dtype=np.int64)
    count = gr.label_groups(used, np.empty(0, dtype=np.int64), np.arange(5), group)
    assert group.tolist() == [0, 0, 1, 1, 2] and count == 3
