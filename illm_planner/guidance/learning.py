"""When an LLM-guided run is good enough to become a few-shot example.

The paper (incremental learning, Eqs. length/time/memory) admits a map and
its waypoints into the few-shot repository when the guided search, compared
with the optimal Opt-A* baseline on the same query, satisfies all of

* ``|L - Lb| / Lb <= theta_length``  (path at most 10 % longer),
* ``T / Tb <= theta_time``           (at most 10 % of the baseline's time),
* ``M / Mb <= theta_memory``         (at most 10 % of its memory),

with all three thresholds 0.1 in the paper. :func:`qualifies` evaluates
them; :class:`illm_planner.guidance.store.FewShotStore` keeps the episodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..core.checks import is_finite_real
from ..core.errors import InputError

__all__ = ["Verdict", "qualifies", "ratio"]


@dataclass(frozen=True)
class Verdict:
    """Outcome of :func:`qualifies`.

    Attributes
    ----------
    ok : bool
        All three conditions hold.
    length_ratio : float
        ``|L - Lb| / Lb`` (relative excess length).
    time_ratio : float
        ``T / Tb``.
    memory_ratio : float
        ``M / Mb``.
    reason : str
        One line naming each condition and whether it held.
    """

    ok: bool
    length_ratio: float
    time_ratio: float
    memory_ratio: float
    reason: str

    def __bool__(self) -> bool:
        return self.ok


def ratio(value: float, base: float) -> float:
    """``value / base`` with the zero-baseline rule of :func:`qualifies`.

    A zero baseline gives 0.0 when ``value`` is zero as well (nothing to
    compare, the two are equal) and ``inf`` otherwise (no finite multiple of
    nothing covers a positive amount).
    """
    if base == 0:
        return 0.0 if value == 0 else math.inf
    return value / base


def _non_negative(v, name: str) -> float:
    if not is_finite_real(v) or v < 0:
        raise InputError(f"{name} must be a finite number >= 0, got {v!r}")
    return float(v)


def qualifies(length: float, length_base: float, time: float, time_base: float,
              memory: float, memory_base: float, theta_length: float = 0.1,
              theta_time: float = 0.1, theta_memory: float = 0.1) -> Verdict:
    """Whether a guided run meets the paper's three admission conditions.

    Parameters
    ----------
    length, length_base : float
        Path length of the guided run and of the optimal baseline (cells).
    time, time_base : float
        Search time of each (seconds, any unit as long as both agree).
    memory, memory_base : float
        Peak memory of each (bytes, any unit as long as both agree).
    theta_length, theta_time, theta_memory : float, default 0.1
        The thresholds; each condition is ``ratio <= theta`` (inclusive).

    Returns
    -------
    Verdict
        Truthy when all three hold.

    Raises
    ------
    InputError
        A measurement or a threshold is negative, non-finite or not a number.

    Notes
    -----
    Zero baselines: a zero length baseline means start == goal; the length
    ratio is then 0 if the guided path is empty too, else ``inf`` (fails).
    Time and memory follow the same rule (see :func:`ratio`): a baseline
    that measured nothing can only be matched by a run that measured nothing,
    so a coarse timer reading 0 never lets a slower run in.
    """
    length, length_base = _non_negative(length, "length"), _non_negative(length_base, "length_base")
    time, time_base = _non_negative(time, "time"), _non_negative(time_base, "time_base")
    memory, memory_base = _non_negative(memory, "memory"), _non_negative(memory_base, "memory_base")
    tl = _non_negative(theta_length, "theta_length")
    tt = _non_negative(theta_time, "theta_time")
    tm = _non_negative(theta_memory, "theta_memory")
    lr = ratio(abs(length - length_base), length_base)
    tr = ratio(time, time_base)
    mr = ratio(memory, memory_base)
    checks = [("length", lr, tl, f"length off by {lr:.3g} of baseline"),
              ("time", tr, tt, f"time {tr:.3g}x baseline"),
              ("memory", mr, tm, f"memory {mr:.3g}x baseline")]
    failed = [f"{text} > {theta:g}" for _, r, theta, text in checks if not r <= theta]
    ok = not failed
    if ok:
        reason = "qualifies: " + "; ".join(f"{text} <= {theta:g}" for _, _, theta, text in checks)
    else:
        reason = "rejected: " + "; ".join(failed)
    return Verdict(ok=ok, length_ratio=lr, time_ratio=tr, memory_ratio=mr, reason=reason)
