"""How ``eif-exec adapt`` chooses between its training lengths (``_reads_better``): a longer
training is kept for more pairs found on the calibration frames, or as many found and a
median error lower by more than the spread between two seeds (``SELECTION_MARGIN``)."""

from __future__ import annotations

from eif_exec.app.adapt_cli import SELECTION_MARGIN, _reads_better


def test_more_pairs_found_reads_better_whatever_the_median() -> None:
    assert _reads_better((-6, 3.0), (-5, 1.0))
    assert not _reads_better((-5, 1.0), (-6, 3.0))


def test_as_many_found_needs_a_median_lower_by_the_margin() -> None:
    assert SELECTION_MARGIN == 0.1
    assert _reads_better((-6, 2.67), (-6, 3.73))  # the real recording's 300 against 150 steps
    assert not _reads_better((-20, 1.29), (-20, 1.32))  # a 2 % gain: not told from chance
    assert not _reads_better((-6, 3.0), (-6, 3.0))
