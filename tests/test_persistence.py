"""Persistence filter against the reference implementation's outputs, plus the numerical edges."""
from __future__ import annotations

import copy
import json
import math

import pytest

from semmap_core.config import PipelineConfig
from semmap_core.persistence import ExponentialPrior, LogUniformPrior, PersistenceFilter, make_filter


def oracle_filter(case) -> PersistenceFilter:
    """The filter of a reference-oracle case: its prior and start time, P_M = P_F = 0.5."""
    pr = case["prior"]
    if pr[0] == "exp":
        prior = ExponentialPrior(float(pr[1]))
        init = float(pr[2]) if len(pr) > 2 else 0.0
    else:
        prior = LogUniformPrior(float(pr[1]), float(pr[2]))
        init = float(pr[3]) if len(pr) > 3 else 0.0
    return PersistenceFilter(prior, 0.5, 0.5, init_time=init)


def oracle_step(f, line: str):
    """One line of an oracle case's stream on ``f``: "u HIT T P_M P_F" updates (None), "p T" predicts."""
    p = line.split()
    if p[0] == "u":
        f.update(p[1] == "1", float(p[2]), p_miss=float(p[3]), p_false_alarm=float(p[4]))
        return None
    return f.predict(float(p[1]))


def _run_case(case, wrap=lambda f: f):
    f = wrap(oracle_filter(case))
    return [x for x in (oracle_step(f, line) for line in case["stream"]) if x is not None]


def test_reproduces_reference_oracle(shared):
    cases = json.loads((shared / "oracles" / "persistence_filter.json").read_text())["cases"]
    assert len(cases) >= 6
    kinds = {c["prior"][0] for c in cases}
    assert kinds == {"exp", "gp"}
    for case in cases:
        got = _run_case(case)
        assert len(got) == len(case["predict_cpp"])
        for a, b in zip(got, case["predict_cpp"]):
            assert a == pytest.approx(b, abs=1e-9), case["prior"]


def test_map_rows_filter_bit_identical_to_standalone(shared):
    """A map object's filter lives in the store's arrays (``RowFilter``): the same stream gives the
    same predictions and state to the last bit, also across the columns' growth, and a deep copy
    is a standalone filter that no longer follows the row."""
    from semmap_core.mapping.store import Columns
    from semmap_core.persistence import RowFilter, write_filter

    cases = json.loads((shared / "oracles" / "persistence_filter.json").read_text())["cases"]
    cols = Columns(1)
    views = []

    def into_row(f):
        slot = cols.alloc()  # each case one more row: the arrays double while earlier rows live on
        write_filter(cols, slot, f)
        views.append(RowFilter(cols, slot))
        return views[-1]

    for case in cases:
        assert _run_case(case, into_row) == _run_case(case)
    alone = [copy.deepcopy(v) for v in views]
    assert len(cols.cls) >= len(cases) > 1 and all(type(a) is PersistenceFilter for a in alone)
    assert [a.state() for a in alone] == [v.state() for v in views]
    t = views[0].last_time
    views[0].update(False, t + 1.0, p_miss=0.1, p_false_alarm=0.1)
    assert views[0].predict(t + 1.0) < alone[0].predict(t + 1.0) and views[0].updates == alone[0].updates + 1


def test_predict_before_update_is_prior():
    f = PersistenceFilter(ExponentialPrior(0.1), 0.2, 0.1, init_time=2.0)
    assert f.predict(2.0) == 1.0
    assert f.predict(7.0) == pytest.approx(math.exp(-0.5), abs=1e-15)
    g = PersistenceFilter(LogUniformPrior(0.01, 1.0), 0.2, 0.1)
    assert 0.0 < g.predict(10.0) < g.predict(1.0) < 1.0


def test_detections_raise_and_misses_lower_belief():
    f = PersistenceFilter(ExponentialPrior(0.01), 0.3, 0.2)
    for t in range(1, 6):
        f.update(True, float(t))
    high = f.predict(5.0)
    for t in range(6, 12):
        f.update(False, float(t))
    assert f.predict(11.0) < 0.5 < high


@pytest.mark.parametrize("prior", [ExponentialPrior(0.001), ExponentialPrior(1.5), LogUniformPrior(1e-3, 2.0)])
def test_long_runs_stay_finite(prior):
    f = PersistenceFilter(prior, 0.6, 0.3)
    for i in range(100_000):
        f.update(i % 3 != 0, i * 0.033)
    p = f.predict(100_000 * 0.033)
    assert math.isfinite(p) and 0.0 <= p <= 1.0
    # a long run of misses must drive the belief to ~0 without nan
    for i in range(100_000, 101_000):
        f.update(False, i * 0.033)
    p = f.predict(101_000 * 0.033)
    assert math.isfinite(p) and p < 1e-3


def test_log_uniform_prior_far_future_is_finite():
    prior = LogUniformPrior(1e-3, 2.0)
    ls = prior.log_survival(1e7)  # E1(2e7) underflows in plain floating point
    assert math.isfinite(ls) and ls < -100


@pytest.mark.parametrize("pm", [0.0, 1.0, 0.5])
@pytest.mark.parametrize("pf", [0.0, 1.0, 0.5])
def test_degenerate_probabilities_stay_finite(pm, pf):
    f = PersistenceFilter(ExponentialPrior(0.1), pm, pf)
    for i in range(200):
        f.update(i % 2 == 0, 0.5 * (i + 1))
        p = f.predict(0.5 * (i + 1))
        assert math.isfinite(p) and 0.0 <= p <= 1.0, (pm, pf, i)


def test_zero_false_alarm_means_detection_proves_presence():
    f = PersistenceFilter(ExponentialPrior(0.1), 0.3, 0.0)
    f.update(False, 1.0)
    f.update(True, 2.0)
    assert f.predict(2.0) == pytest.approx(1.0, abs=1e-12)


def test_zero_miss_means_miss_proves_absence():
    f = PersistenceFilter(ExponentialPrior(0.1), 0.0, 0.3)
    f.update(True, 1.0)
    f.update(False, 2.0)
    assert f.predict(2.0) == 0.0


def test_make_filter_and_deepcopy():
    cfg = PipelineConfig().persistence
    static = make_filter(cfg, dynamic=False, t=10.0)
    dynamic = make_filter(cfg, dynamic=True, t=10.0)
    assert static.predict(10.0) == dynamic.predict(10.0) == 1.0
    assert dynamic.predict(12.0) == pytest.approx(math.exp(-3.0))
    assert static.predict(12.0) == pytest.approx(math.exp(-0.002))
    static.update(False, 11.0)
    snap = copy.deepcopy(static)
    static.update(False, 12.0)
    assert snap.predict(12.0) > static.predict(12.0)
    lu = make_filter(cfg.model_copy(update={"prior": "log_uniform"}), dynamic=True, t=0.0)
    assert isinstance(lu.prior, LogUniformPrior) and 0.0 < lu.predict(1.0) < 1.0
