"""The seed-statistics type and its single-seed convention; IQM and the stratified bootstrap."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from laeo_algo.stats import SeedStats, iqm, standard_error, stratified_bootstrap_ci

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def test_mean_and_standard_error_over_seeds() -> None:
    s = SeedStats.of([0.2, 0.4, 0.9], seeds=[0, 1, 2])
    assert s.mean == pytest.approx(0.5)
    assert s.stderr == pytest.approx(np.std([0.2, 0.4, 0.9], ddof=1) / np.sqrt(3))
    assert s.values == (0.2, 0.4, 0.9) and s.seeds == (0, 1, 2) and s.n == 3
    assert str(s) == "50.0 ± 20.8%"
    assert SeedStats.of([0.5, 0.7], seeds=[3, 9]).seeds == (3, 9)


def test_single_seed_has_no_standard_error_everywhere() -> None:
    s = SeedStats.of([0.3])
    assert math.isnan(s.stderr) and math.isnan(standard_error([0.3]))
    assert s.to_json()["stderr"] is None and s.stderr_or_none() is None
    assert s.format() == "30.0 ± —%"
    # a single seed never "differs": no verdict from one run
    assert not s.differs_from(SeedStats.of([0.9, 0.95, 0.92]))


def test_json_round_trip_is_exact_and_serialisable() -> None:
    for values in ([0.3], [0.1, 0.25, 0.5]):
        s = SeedStats.of(values, seeds=range(10, 10 + len(values)))
        text = json.dumps(s.to_json())  # no nan in the JSON
        back = SeedStats.from_json(json.loads(text))
        assert back.values == s.values and back.seeds == s.seeds and back.mean == s.mean
        assert (math.isnan(back.stderr) and math.isnan(s.stderr)) or back.stderr == s.stderr
    assert SeedStats.of([0.12345, 0.5]).to_json(digits=2)["values"] == [0.12, 0.5]


def test_differs_uses_the_standard_error_of_the_difference() -> None:
    a, b = SeedStats.of([0.50, 0.52, 0.54]), SeedStats.of([0.30, 0.32, 0.34])
    assert a.differs_from(b) and b.differs_from(a)
    close = SeedStats.of([0.49, 0.55, 0.51])
    assert not a.differs_from(close)
    gap = abs(a.mean - close.mean) / math.hypot(a.stderr, close.stderr)
    assert a.differs_from(close, k=gap * 0.99) and not a.differs_from(close, k=gap * 1.01)


@pytest.mark.parametrize(
    ("values", "seeds", "match"),
    [([], None, "one value per training seed"), ([0.1, 0.2], [0], "2 values but 1 seeds")],
)
def test_bad_input_is_one_clear_error(values, seeds, match) -> None:
    with pytest.raises(ValueError, match=match):
        SeedStats.of(values, seeds)


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    assert iqm([1, 2, 3, 4]) == pytest.approx(2.5)  # trims one each side
    assert iqm([0, 0, 1, 1, 1, 1, 5, 100]) == pytest.approx(1.0)  # outliers ignored
    assert iqm([7.0]) == 7.0
    rng = np.random.default_rng(3)
    x = rng.normal(size=400)
    lo, hi = np.quantile(x, [0.25, 0.75])
    assert iqm(x) == pytest.approx(x[(x >= lo) & (x <= hi)].mean(), abs=0.02)
    with pytest.raises(ValueError, match="at least one value"):
        iqm([])


def test_stratified_bootstrap_ci_covers_the_point_and_resamples_within_tasks() -> None:
    scores = {"a": [0.5, 0.6, 0.55], "b": [0.1, 0.2, 0.15], "c": [0.9, 0.8, 0.85]}
    point, low, high = stratified_bootstrap_ci(scores, rng=np.random.default_rng(1), reps=500)
    assert point == pytest.approx(iqm(np.concatenate(list(scores.values()))))
    assert low <= point <= high and high - low < 0.3
    # the same Generator seed gives the same interval
    again = stratified_bootstrap_ci(scores, rng=np.random.default_rng(1), reps=500)
    assert again == (point, low, high)
    # identical seeds within each task: every resample equals the point (stratified)
    flat = {"a": [0.4] * 3, "b": [0.8] * 3}
    p, lo, hi = stratified_bootstrap_ci(flat, statistic=np.mean, reps=50)
    assert p == lo == hi == pytest.approx(0.6)
    with pytest.raises(ValueError, match="level"):
        stratified_bootstrap_ci(scores, level=1.5)


def test_old_name_warns_and_is_the_new_type() -> None:
    import sys

    import laeo_algo

    # ``laeo_algo.evaluate`` is the function; the module is in sys.modules
    for owner in (laeo_algo, sys.modules["laeo_algo.evaluate"]):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert owner.SeedSummary is SeedStats
        assert any(issubclass(w.category, DeprecationWarning) for w in caught)
