"""The numbers of a table entry: the Wilson score interval and the entry's text."""

import pytest

from rcp_maniskill.stats import Summary, summarise, wilson


def test_wilson_matches_the_known_value_and_stays_inside_0_1_at_the_edges():
    lo, hi = wilson(40, 50)
    assert lo == pytest.approx(0.670, abs=1e-3) and hi == pytest.approx(0.888, abs=1e-3)
    lo0, hi0 = wilson(0, 50)
    assert lo0 == 0.0 and hi0 == pytest.approx(0.0714, abs=1e-3)  # none of 50: still up to ~7 %
    loN, hiN = wilson(50, 50)
    assert hiN == 1.0 and loN == pytest.approx(1 - 0.0714, abs=1e-3)  # symmetric to 0/n
    assert wilson(0, 0) == (0.0, 1.0)  # no episode: nothing known
    assert wilson(3, 4, z=0.0) == (0.75, 0.75)  # z = 0: the rate itself
    assert wilson(400, 500)[1] - wilson(400, 500)[0] < wilson(40, 50)[1] - wilson(40, 50)[0]  # more episodes, narrower
    with pytest.raises(ValueError):
        wilson(51, 50)


def test_an_entry_reads_mean_std_and_the_pooled_interval():
    cells = [dict(success_rate=r, episodes=[dict(success=j < 50 * r) for j in range(50)]) for r in (0.7, 0.9)]
    s = summarise(cells)
    assert (s.successes, s.episodes) == (80, 100)
    assert s.text() == "80.0 ± 10.0 [71–87]" and s.text(bold=True) == "**80.0 ± 10.0 [71–87]**"
    assert s.text(std=False, digits=0) == "80 [71–87]"
    assert Summary([], 0, 0).text() == "–"
