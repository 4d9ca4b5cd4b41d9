"""Change coding (adapters/change_coding.py): gates, the exact copy where they are closed, and code flicker."""

import numpy as np
import pytest

from adapters import change_coding as cc


def frames(b=2, size=16, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, size, size, 3), dtype=np.uint8)


def test_changed_pixels_respect_the_threshold_in_any_channel():
    a = np.full((1, 8, 8, 3), 100, np.uint8)
    b = a.copy()
    b[0, 1, 2, 1] = 102  # 2 grey levels: below the threshold
    b[0, 5, 6, 2] = 97   # 3 grey levels: a change
    got = cc.changed_pixels(a, b)
    assert got.shape == (1, 8, 8) and got.sum() == 1 and got[0, 5, 6]
    with pytest.raises(ValueError, match="uint8 frames"):
        cc.changed_pixels(a.astype(np.float32), b)
    with pytest.raises(ValueError, match="one shape"):
        cc.changed_pixels(a, b[:, :4])


def test_cells_dilate_and_upsample():
    px = np.zeros((1, 16, 16), bool)
    px[0, 9, 1] = True  # cell (2, 0) of a 4-pixel grid
    cells = cc.cells_of(px, 4)
    assert cells.shape == (1, 4, 4) and cells.sum() == 1 and cells[0, 2, 0]
    grown = cc.dilate(cells, 1)
    assert grown[0].sum() == 6 and grown[0, 1:4, 0:2].all()  # clipped at the border
    assert cc.upsample(cells, 4).shape == (1, 16, 16) and cc.upsample(cells, 4)[0, 8:12, 0:4].all()
    with pytest.raises(ValueError, match="multiple of the cell size"):
        cc.cells_of(np.zeros((1, 10, 16), bool), 4)


def test_composite_copies_the_reference_exactly_where_the_gate_is_closed():
    ref = frames()
    change = np.random.default_rng(1).normal(0, 40, ref.shape).astype(np.float32)
    gate = np.zeros(ref.shape[:3], bool)
    gate[:, 4:8, 4:8] = True
    out = cc.composite(ref, change, gate)
    assert out.dtype == np.uint8
    assert np.array_equal(out[~gate], ref[~gate])
    expected = np.clip(np.rint(ref.astype(np.float32) + change), 0, 255).astype(np.uint8)
    assert np.array_equal(out[gate], expected[gate])


def test_code_gate_opens_a_margin_around_changed_codes():
    before = np.zeros((1, 4, 4), np.int64)
    after = before.copy()
    after[0, 0, 3] = 7
    gate = cc.code_gate(before, after, cell=8, margin=1)
    assert gate.shape == (1, 32, 32)
    assert gate[0, 0:16, 16:32].all() and not gate[0, 16:, :].any() and not gate[0, :, :16].any()


def test_flicker_counts_marked_cells_whose_pixels_and_neighbours_are_identical():
    a = np.zeros((1, 16, 16, 3), np.uint8)
    b = a.copy()
    b[0, 0, 0] = 50  # the top-left 4x4 cell really changes
    marked = np.zeros((1, 4, 4), bool)
    marked[0, 0, 0] = True   # right
    marked[0, 1, 1] = True   # a neighbour of the change: not static
    marked[0, 3, 3] = True   # static: flicker
    got = cc.flicker(marked, a, b, cell=4)
    assert got["cells"] == 16 and got["flicker"] == pytest.approx(1 / 16)
    assert got["flicker_of_marked"] == pytest.approx(1 / 3)
    assert got["changed"] == pytest.approx(1 / 16) and got["marked"] == pytest.approx(3 / 16)
    assert got["missed"] == 0.0
    assert cc.flicker(np.zeros_like(marked), a, b, cell=4)["missed"] == 1.0  # the one visible change, unmarked
    with pytest.raises(ValueError, match="gate_cells"):
        cc.flicker(marked[:, :2], a, b, cell=4)
