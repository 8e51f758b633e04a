"""The one percentile summary (hil.stats) against numpy's definitions, and its users' keys."""

import numpy as np
import pytest

from hil.loop import FixedStepLoop, LoopConfig
from hil.stats import SUMMARY_KEYS, format_summary, summary


def test_summary_keys_and_values_against_numpy():
    rng = np.random.default_rng(3)
    x = rng.exponential(20.0, 5000)
    s = summary(x)
    assert tuple(s) == SUMMARY_KEYS == ("n", "p50", "p99", "p99_9", "max", "mean")
    assert s["n"] == 5000
    assert s["p50"] == pytest.approx(np.median(x))
    assert s["p99"] == pytest.approx(np.quantile(x, 0.99))
    assert s["p99_9"] == pytest.approx(np.quantile(x, 0.999))
    assert (s["max"], s["mean"]) == (pytest.approx(x.max()), pytest.approx(x.mean()))
    assert summary([1, 2, 3, 4])["p50"] == 2.5  # interpolated, in the samples' unit
    assert summary(list(x)) == s  # any iterable


def test_empty_summary_and_format():
    s = summary([])
    assert s["n"] == 0 and all(s[k] is None for k in SUMMARY_KEYS[1:])
    assert format_summary(s) == "n/a"
    assert format_summary(summary([1.0, 3.0])) == "p50 2.0  p99 3.0  p99.9 3.0  max 3.0"


def test_loop_report_numbers_are_the_summary_of_its_own_samples():
    rep = FixedStepLoop(LoopConfig(period_s=1e-3)).run(lambda k, t: True, 300)
    s = summary(rep.work_ns / 1e3)
    assert set(rep.work_us) <= set(SUMMARY_KEYS)
    for k in rep.work_us:
        assert rep.work_us[k] == pytest.approx(s[k])
