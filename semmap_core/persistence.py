"""Persistence filter (Rosen, Mason, Leonard, ICRA 2016): the exact recursive Bayesian belief that
a map feature is still present, given a stream of detector outputs y_i at times t_i.

With S(t) the survival prior (probability the feature survives past t), P_M the miss and P_F the
false-alarm probability, the filter keeps, for the first N observations,

    l_N = prod_i  [y_i ? 1 - P_M : P_M]                       (likelihood if still present at t_N)
    L_N = (L_{N-1} + l_{N-1} (S(t_{N-1}) - S(t_N))) * [y_N ? P_F : 1 - P_F],  L_0 = 0, S(t_0) = 1
    p(Y) = L_N + l_N S(t_N),   predict(t) = l_N S(t) / p(Y)   (predict(t) = S(t) before any update)

Everything is kept in logs (log l, log L, log p(Y)) so that 10^5 updates neither underflow nor lose
precision; sums and differences use log-sum-exp forms that are exact for -inf (a probability of 0).
``RowFilter`` is the same filter with its terms in a row of an array (the map keeps all its objects'
filters in one array, ``mapping.store.Columns.filt``).
"""
from __future__ import annotations

import math
from functools import lru_cache

from scipy.special import exp1

_NEG_INF = -math.inf
# Probabilities used only when an update would make the evidence p(Y) exactly zero (see _update).
_CLAMP = 1e-15


def _logsum(a: float, b: float) -> float:
    """log(e^a + e^b), exact when either is -inf."""
    if a < b:
        a, b = b, a
    if b == _NEG_INF:
        return a
    return a + math.log1p(math.exp(b - a))


def _logdiff(a: float, b: float) -> float:
    """log(e^a - e^b) for a >= b; -inf when they are equal (or both -inf)."""
    if b == _NEG_INF:
        return a
    if b >= a:
        return _NEG_INF
    e = math.exp(b - a)
    if e == 1.0:  # b within an ulp below a: log1p(-1) would raise; expm1 keeps the tiny difference
        return a + math.log(-math.expm1(b - a))
    return a + math.log1p(-e)


def _log(p: float) -> float:
    return math.log(p) if p > 0.0 else _NEG_INF


def _log1m(p: float) -> float:
    """log(1 - p), -inf for p = 1."""
    return math.log1p(-p) if p < 1.0 else _NEG_INF


def _log_e1(x: float) -> float:
    """log of the exponential integral E1(x) for x > 0, finite for any x (E1 underflows past ~700)."""
    if x < 600.0:
        return math.log(float(exp1(x)))
    # Asymptotic series E1(x) = e^-x / x * sum_k (-1)^k k! / x^k; at x >= 600 twenty terms are far
    # below double precision.
    s, term = 1.0, 1.0
    for k in range(1, 20):
        term *= -k / x
        s += term
    return -x - math.log(x) + math.log(s)


class ExponentialPrior:
    """S(t) = exp(-rate * t) for t >= 0 (t measured from the filter's init time); 1 before."""

    def __init__(self, rate: float) -> None:
        if not (rate >= 0.0 and math.isfinite(rate)):
            raise ValueError(f"exponential prior rate must be a finite number >= 0, got {rate}")
        self.rate = float(rate)

    def log_survival(self, dt: float) -> float:
        return -self.rate * dt if dt > 0.0 else 0.0

    def state(self) -> dict:
        return {"kind": "exponential", "rate": self.rate}


class LogUniformPrior:
    """Rosen et al.'s general-purpose prior: an exponential whose rate is log-uniform on
    [lower, upper], i.e. S(t) = (E1(lower t) - E1(upper t)) / ln(upper / lower)."""

    def __init__(self, lower: float, upper: float) -> None:
        if not (0.0 < lower < upper and math.isfinite(upper)):
            raise ValueError(f"log-uniform prior needs 0 < lower < upper, got {lower}, {upper}")
        self.lower = float(lower)
        self.upper = float(upper)
        self._log_norm = math.log(math.log(self.upper) - math.log(self.lower))

    def log_survival(self, dt: float) -> float:
        if dt <= 0.0:
            return 0.0
        return _logdiff(_log_e1(dt * self.lower), _log_e1(dt * self.upper)) - self._log_norm

    def state(self) -> dict:
        return {"kind": "log_uniform", "lower": self.lower, "upper": self.upper}


def prior_from_state(state: dict) -> ExponentialPrior | LogUniformPrior:
    """The prior a ``state()`` describes; ValueError naming what is wrong."""
    if not isinstance(state, dict):
        raise ValueError(f"prior must be an object, got {state!r}")
    kind = state.get("kind")
    try:
        if kind == "exponential":
            return ExponentialPrior(_number(state, "rate"))
        if kind == "log_uniform":
            return LogUniformPrior(_number(state, "lower"), _number(state, "upper"))
    except (TypeError, KeyError) as exc:
        raise ValueError(f"prior {state!r}: {exc}") from None
    raise ValueError(f"prior kind must be 'exponential' or 'log_uniform', got {kind!r}")


def _number(state: dict, key: str, log: bool = False) -> float:
    """A finite number of a saved state; with ``log``, None stands for -inf (the log of a zero
    probability, which JSON cannot write)."""
    if key not in state:
        raise ValueError(f"has no {key!r}")
    v = state[key]
    if log and v is None:
        return _NEG_INF
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{key} must be a finite number{' or null' if log else ''}, got {v!r}")
    return float(v)


def _step(log_l: float, log_L: float, log_s_last: float, y: bool, log_s_now: float, pm: float,
          pf: float) -> tuple[float, float, float]:
    # Mass of "vanished between t_{N-1} and t_N": l_{N-1} (S(t_{N-1}) - S(t_N)).
    vanished = log_l + _logdiff(log_s_last, log_s_now)
    log_L = _logsum(log_L, vanished) + (_log(pf) if y else _log1m(pf))
    log_l = log_l + (_log1m(pm) if y else _log(pm))
    log_evidence = _logsum(log_L, log_l + log_s_now)
    return log_l, log_L, log_evidence


def fold(prior: ExponentialPrior | LogUniformPrior, init_time: float, last_time: float, log_s_last: float,
         log_l: float, log_L: float, detected: bool, t: float, pm: float,
         pf: float) -> tuple[float, float, float, float, float]:
    """One detector output folded into a filter's terms (``PersistenceFilter.update`` on plain
    values, for filters kept in arrays): the new (t_N, log S(t_N), log l_N, log L_N, log p(Y))."""
    t = max(float(t), last_time)
    log_s_now = prior.log_survival(t - init_time)
    state = _step(log_l, log_L, log_s_last, bool(detected), log_s_now, pm, pf)
    if state[2] == _NEG_INF:
        # P_M or P_F of exactly 0 or 1 can make this observation impossible under both
        # hypotheses (p(Y) = 0, posterior 0/0). Then we read the probability as "almost": the
        # same update with both clamped into [1e-15, 1 - 1e-15], which keeps everything finite.
        state = _step(log_l, log_L, log_s_last, bool(detected), log_s_now, min(max(pm, _CLAMP), 1 - _CLAMP),
                      min(max(pf, _CLAMP), 1 - _CLAMP))
    return (t, log_s_now) + state


def belief(log_l: float, log_evidence: float, log_s: float) -> float:
    """predict's posterior l_N S(t) / p(Y) from its logs (at most 1)."""
    return float(min(1.0, math.exp(log_l - log_evidence + log_s)))


class PersistenceFilter:
    """Belief that one feature persists. Times are absolute seconds; the prior is evaluated at
    t - init_time as in the reference implementation."""

    def __init__(self, prior: ExponentialPrior | LogUniformPrior, p_miss: float, p_false_alarm: float,
                 init_time: float = 0.0) -> None:
        self.prior = prior
        self.p_miss = float(p_miss)
        self.p_false_alarm = float(p_false_alarm)
        self.init_time = float(init_time)
        self.last_time = float(init_time)  # t_N (t_0 = init time, where S = 1)
        self._log_s_last = 0.0  # log S(t_N), kept so each update evaluates the prior once
        self.updates = 0
        self._log_l = 0.0  # log l_N
        self._log_L = _NEG_INF  # log L_N
        self._log_evidence = 0.0  # log p(Y)

    def log_survival(self, t: float) -> float:
        return self.prior.log_survival(t - self.init_time)

    def update(self, detected: bool, t: float, p_miss: float | None = None,
               p_false_alarm: float | None = None) -> None:
        """Fold in one detector output at time t.

        Observations must come in time order; a t earlier than the last update is treated as the
        last update's time (frames carrying the same or a jittered timestamp must not crash a run).
        """
        pm = self.p_miss if p_miss is None else float(p_miss)
        pf = self.p_false_alarm if p_false_alarm is None else float(p_false_alarm)
        self.last_time, self._log_s_last, self._log_l, self._log_L, self._log_evidence = fold(
            self.prior, self.init_time, self.last_time, self._log_s_last, self._log_l, self._log_L,
            detected, t, pm, pf)
        self.updates += 1

    def predict(self, t: float) -> float:
        """Posterior probability that the feature is still present at time t (t before the last
        update is read as the last update's time: the filter answers about now and the future)."""
        t = max(float(t), self.last_time)
        if self.updates == 0:
            return math.exp(self.log_survival(t))
        return belief(self._log_l, self._log_evidence, self.log_survival(t))

    # ---- saved maps (map_io): the whole state, so that a loaded filter continues exactly
    def state(self) -> dict:
        """The filter as plain JSON values: prior, P_M, P_F, times and the recursion's logs (a log
        of a zero probability, -inf, as None). ``from_state(f.state())`` updates and predicts
        exactly as ``f`` does."""
        def enc(x: float) -> float | None:
            return None if x == _NEG_INF else float(x)

        return {"prior": self.prior.state(), "p_miss": self.p_miss, "p_false_alarm": self.p_false_alarm,
                "init_time": self.init_time, "last_time": self.last_time, "updates": self.updates,
                "log_s_last": enc(self._log_s_last), "log_l": enc(self._log_l), "log_L": enc(self._log_L),
                "log_evidence": enc(self._log_evidence)}

    @classmethod
    def from_state(cls, state: dict, time_shift: float = 0.0) -> "PersistenceFilter":
        """The filter of a ``state()``; ``time_shift`` (s) is added to its times (a recording on
        another clock: the prior depends on t - init_time only, so the shift changes nothing
        else). Raises ValueError naming the bad key."""
        if not isinstance(state, dict):
            raise ValueError(f"filter must be an object, got {state!r}")
        prior = prior_from_state(state.get("prior"))
        pm, pf = _number(state, "p_miss"), _number(state, "p_false_alarm")
        if not (0.0 <= pm <= 1.0 and 0.0 <= pf <= 1.0):
            raise ValueError(f"p_miss and p_false_alarm must lie in [0, 1], got {pm}, {pf}")
        updates = state.get("updates")
        if isinstance(updates, bool) or not isinstance(updates, int) or updates < 0:
            raise ValueError(f"updates must be an integer >= 0, got {updates!r}")
        init, last = _number(state, "init_time") + time_shift, _number(state, "last_time") + time_shift
        if last < init:
            raise ValueError(f"last_time {last - time_shift} is before init_time {init - time_shift}")
        logs = [_number(state, k, log=True) for k in ("log_s_last", "log_l", "log_L", "log_evidence")]
        if any(v > 1e-9 for v in logs):
            raise ValueError("log_s_last, log_l, log_L and log_evidence are logs of probabilities (<= 0)")
        f = cls(prior, pm, pf, init_time=init)
        f.last_time, f.updates = last, updates
        f._log_s_last, f._log_l, f._log_L, f._log_evidence = logs
        return f


# A filter kept as a row of an array (``RowFilter``; the map's ``Columns.filt``): its times, logs,
# P_M, P_F, update count and prior (kind 0: exponential with rate a; kind 1: log-uniform on [a, b]).
F_INIT, F_LAST, F_LOG_S, F_LOG_L, F_LOG_LL, F_LOG_EV, F_PM, F_PF, F_N, F_KIND, F_A, F_B = range(12)
FILTER_TERMS = 12


@lru_cache(maxsize=256)
def _prior(kind: int, a: float, b: float) -> ExponentialPrior | LogUniformPrior:
    # priors never change once built, so rows with the same one share it
    return ExponentialPrior(a) if kind == 0 else LogUniformPrior(a, b)


def write_filter(cols, slot: int, f: PersistenceFilter) -> None:
    """Copy the whole state of ``f`` into row ``slot`` of ``cols.filt``."""
    p = f.prior
    if isinstance(p, ExponentialPrior):
        kind, a, b = 0, p.rate, 0.0
    elif isinstance(p, LogUniformPrior):
        kind, a, b = 1, p.lower, p.upper
    else:
        raise TypeError(f"a map object's filter needs an exponential or log-uniform prior, got {p!r}")
    cols.filt[slot] = (f.init_time, f.last_time, f._log_s_last, f._log_l, f._log_L, f._log_evidence,
                       f.p_miss, f.p_false_alarm, f.updates, kind, a, b)


def _fterm(col: int, kind: type = float):
    def get(self):
        return kind(self._cols.filt[self._slot, col])

    def set_(self, value):
        self._cols.filt[self._slot, col] = value

    return property(get, set_)


class RowFilter(PersistenceFilter):
    """A filter as a view of row ``slot`` of ``cols.filt`` (a map object's row of the map's
    ``Columns``; ``cols.filt`` may be replaced by a grown array): the ``PersistenceFilter``
    API (update, predict, state) on the row's terms. Update and predict run the standalone filter's
    own recursion (``fold``, ``belief``) on the row's values, so both give bit-identical
    results; a deep copy is a standalone filter with the same state."""

    init_time = _fterm(F_INIT)
    last_time = _fterm(F_LAST)
    _log_s_last = _fterm(F_LOG_S)
    _log_l = _fterm(F_LOG_L)
    _log_L = _fterm(F_LOG_LL)
    _log_evidence = _fterm(F_LOG_EV)
    p_miss = _fterm(F_PM)
    p_false_alarm = _fterm(F_PF)
    updates = _fterm(F_N, int)

    def __init__(self, cols, slot: int) -> None:  # a view: no state of its own
        self._cols, self._slot = cols, slot

    @property
    def prior(self) -> ExponentialPrior | LogUniformPrior:
        r = self._cols.filt[self._slot]
        return _prior(int(r[F_KIND]), float(r[F_A]), float(r[F_B]))

    def detached(self) -> PersistenceFilter:
        """A standalone filter with this row's state."""
        r = self._cols.filt[self._slot].tolist()
        f = PersistenceFilter.__new__(PersistenceFilter)
        (f.init_time, f.last_time, f._log_s_last, f._log_l, f._log_L, f._log_evidence,
         f.p_miss, f.p_false_alarm) = r[:8]
        f.updates, f.prior = int(r[F_N]), _prior(int(r[F_KIND]), r[F_A], r[F_B])
        return f

    def update(self, detected: bool, t: float, p_miss: float | None = None,
               p_false_alarm: float | None = None) -> None:
        self.update_predict(detected, t, p_miss, p_false_alarm)

    def update_predict(self, detected: bool, t: float, p_miss: float | None = None,
                       p_false_alarm: float | None = None) -> float:
        """``update`` then ``predict(t)`` with one read and one write of the row (predict at the
        update's time reuses its S(t_N))."""
        r = self._cols.filt[self._slot]
        init, last, log_s, log_l, log_L, _, pm, pf, n, kind, a, b = r.tolist()
        new = fold(_prior(int(kind), a, b), init, last, log_s, log_l, log_L, detected, t,
                   pm if p_miss is None else float(p_miss), pf if p_false_alarm is None else float(p_false_alarm))
        r[F_LAST:F_N + 1] = new + (pm, pf, n + 1.0)
        return belief(new[2], new[4], new[1])

    def predict(self, t: float) -> float:
        init, last, _, log_l, _, log_ev, _, _, n, kind, a, b = self._cols.filt[self._slot].tolist()
        t = max(float(t), last)
        log_s = _prior(int(kind), a, b).log_survival(t - init)
        return math.exp(log_s) if n == 0 else belief(log_l, log_ev, log_s)

    def __deepcopy__(self, memo: dict) -> PersistenceFilter:
        return self.detached()


def make_filter(cfg, dynamic: bool, t: float) -> PersistenceFilter:
    """The filter of a new map object created at time t, from the ``persistence`` config section.

    Exponential prior: the paper's per-type rates (static_rate / dynamic_rate). Log-uniform prior:
    the rates range over [rate / span, rate * span] (``log_uniform_span``, default 100) around the
    type's rate, so the type still sets the expected lifetime but the filter stays open to much
    shorter and much longer ones (Rosen et al.'s general-purpose prior; the paper uses exponentials).
    """
    rate = cfg.dynamic_rate if dynamic else cfg.static_rate
    if cfg.prior == "log_uniform":
        rate = max(rate, 1e-9)
        prior: ExponentialPrior | LogUniformPrior = LogUniformPrior(
            rate / cfg.log_uniform_span, rate * cfg.log_uniform_span)
    else:
        prior = ExponentialPrior(rate)
    return PersistenceFilter(prior, cfg.p_miss, cfg.p_false_alarm, init_time=t)


__all__ = ["FILTER_TERMS", "ExponentialPrior", "LogUniformPrior", "PersistenceFilter", "RowFilter", "belief", "fold",
           "make_filter", "prior_from_state", "write_filter"]
