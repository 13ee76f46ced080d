"""Persistence filter (Rosen, Mason, Leonard, ICRA 2016): the exact recursive Bayesian belief that
a map feature is still present, given a stream of detector outputs y_i at times t_i.

With S(t) the survival prior (probability the feature survives past t), P_M the miss and P_F the
false-alarm probability, the filter keeps, for the first N observations,

    l_N = prod_i  [y_i ? 1 - P_M : P_M]                       (likelihood if still present at t_N)
    L_N = (L_{N-1} + l_{N-1} (S(t_{N-1}) - S(t_N))) * [y_N ? P_F : 1 - P_F],  L_0 = 0, S(t_0) = 1
    p(Y) = L_N + l_N S(t_N),   predict(t) = l_N S(t) / p(Y)   (predict(t) = S(t) before any update)

Everything is kept in logs (log l, log L, log p(Y)) so that 10^5 updates neither underflow nor lose
precision; sums and differences use log-sum-exp forms that are exact for -inf (a probability of 0).
"""
from __future__ import annotations

import math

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
        t = max(float(t), self.last_time)
        log_s_now = self.log_survival(t)
        state = self._step(bool(detected), log_s_now, pm, pf)
        if state[2] == _NEG_INF:
            # P_M or P_F of exactly 0 or 1 can make this observation impossible under both
            # hypotheses (p(Y) = 0, posterior 0/0). Then we read the probability as "almost": the
            # same update with both clamped into [1e-15, 1 - 1e-15], which keeps everything finite.
            state = self._step(bool(detected), log_s_now, min(max(pm, _CLAMP), 1 - _CLAMP),
                               min(max(pf, _CLAMP), 1 - _CLAMP))
        self._log_l, self._log_L, self._log_evidence = state
        self.last_time = t
        self._log_s_last = log_s_now
        self.updates += 1

    def _step(self, y: bool, log_s_now: float, pm: float, pf: float) -> tuple[float, float, float]:
        # Mass of "vanished between t_{N-1} and t_N": l_{N-1} (S(t_{N-1}) - S(t_N)).
        vanished = self._log_l + _logdiff(self._log_s_last, log_s_now)
        log_L = _logsum(self._log_L, vanished) + (_log(pf) if y else _log1m(pf))
        log_l = self._log_l + (_log1m(pm) if y else _log(pm))
        log_evidence = _logsum(log_L, log_l + log_s_now)
        return log_l, log_L, log_evidence

    def predict(self, t: float) -> float:
        """Posterior probability that the feature is still present at time t (t before the last
        update is read as the last update's time: the filter answers about now and the future)."""
        t = max(float(t), self.last_time)
        if self.updates == 0:
            return math.exp(self.log_survival(t))
        return float(min(1.0, math.exp(self._log_l - self._log_evidence + self.log_survival(t))))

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


__all__ = ["ExponentialPrior", "LogUniformPrior", "PersistenceFilter", "make_filter", "prior_from_state"]
