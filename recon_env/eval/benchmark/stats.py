"""Statistics of a benchmark: means with Student-t confidence intervals over the environment
seeds (:func:`mean_ci`), and across the training seeds of a recipe the interquartile mean and
the probability of improvement with stratified-bootstrap intervals computed by rliable
(:func:`across_seeds`, :func:`performance_profiles`; the ``stats`` extra)."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


def t_ppf(p: float, df: float) -> float:
    """Quantile of Student's t distribution with ``df`` > 0 degrees of freedom, 0 < p < 1
    (:func:`scipy.stats.t.ppf`); raises ``ValueError`` outside those ranges (scipy returns
    NaN there)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if not df > 0:
        raise ValueError(f"df must be > 0, got {df}")
    from scipy import stats  # imported on first use: the CLI's other commands do not need it

    return float(stats.t.ppf(p, df))


@dataclass(frozen=True)
class Stat:
    """Mean and 95 % confidence interval of n values (Student t, n - 1 dof).

    half_width = t_{0.975, n-1} s / sqrt(n) with s the sample standard deviation (ddof 1);
    NaN for n < 2. Non-finite or missing values are left out (n counts the others).
    """

    mean: float
    std: float
    half_width: float
    n: int

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width


def mean_ci(values: Iterable[float | None], confidence: float = 0.95) -> Stat:
    """:class:`Stat` of the finite values in ``values``."""
    x = np.array([v for v in values if v is not None], dtype=np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Stat(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n < 2:
        return Stat(mean, math.nan, math.nan, 1)
    std = float(x.std(ddof=1))
    t = t_ppf(0.5 + 0.5 * confidence, n - 1)
    return Stat(mean, std, t * std / math.sqrt(n), n)


# ---------------------------------------------------------------- across training seeds
#: The one-line hint where rliable (the statistics across training seeds) is missing. rliable
#: 1.2.0 pins arch < 8, whose releases do not import under pandas 3: the ``stats`` extra
#: brings arch 8 and the rest of rliable's dependencies, rliable itself goes in without them.
RLIABLE_HINT = (
    "the statistics across training seeds need rliable: pip install 'recon-env[stats]' "
    "&& pip install --no-deps rliable==1.2.0"
)
#: Bootstrap replications of the intervals (rliable's default for performance profiles).
DEFAULT_REPS = 2000
#: The seed of numpy's global generator while rliable resamples (its StratifiedBootstrap
#: draws from ``np.random``); the caller's global state is restored after.
BOOTSTRAP_SEED = 0
#: Verdicts of the probability of improvement P over the baseline: won where the interval's
#: lower end is above 0.5, lost where its upper end is below 0.5, else no difference.
WON, LOST, TIE = "won", "lost", "no difference"
#: What a :class:`SeedStat`'s interval is over: the training seeds and the environment seeds
#: (K > 1), or the environment seeds only (K = 1).
OVER_TRAINING = "training seeds and environment seeds"
OVER_EPISODES = "environment seeds only (one policy: not across training seeds)"


def require_rliable() -> tuple[Any, Any]:
    """rliable's ``library`` and ``metrics`` modules; :class:`BenchmarkError` with
    :data:`RLIABLE_HINT` where it (or arch, its bootstrap) is missing or does not import."""
    from recon_env.eval.benchmark.errors import BenchmarkError

    try:
        from rliable import library, metrics
    except Exception as exc:  # ImportError, or arch failing at import under its pandas
        raise BenchmarkError(f"{RLIABLE_HINT} ({type(exc).__name__}: {exc})") from None
    return library, metrics


def _bootstraps(library: Any) -> tuple[type, type]:
    """rliable's two stratified bootstraps, taking arch's own seed argument: rliable 1.2.0
    passes ``random_state`` to arch, which arch 8 no longer accepts (it would read it as
    data). The classes are rliable's (their resampling); only that argument is dropped
    (rliable resamples from ``np.random``, seeded by :func:`_global_seed`)."""
    import arch.bootstrap as arch_bs

    class _IID(arch_bs.IIDBootstrap):
        def __init__(self, *args: Any, random_state: Any = None, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)

    class _Independent(arch_bs.IndependentSamplesBootstrap):
        def __init__(self, *args: Any, random_state: Any = None, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)

    class Stratified(library.StratifiedBootstrap, _IID):
        pass

    class StratifiedIndependent(library.StratifiedIndependentBootstrap, _Independent):
        pass

    return Stratified, StratifiedIndependent


_RNG_LOCK = threading.Lock()


@contextlib.contextmanager
def _global_seed(seed: int) -> Iterator[None]:
    """numpy's global generator seeded with ``seed`` (rliable draws from it), restored after."""
    with _RNG_LOCK:
        state = np.random.get_state()  # noqa: NPY002 (rliable draws from the global one)
        np.random.seed(seed)  # noqa: NPY002
        try:
            yield
        finally:
            np.random.set_state(state)  # noqa: NPY002


def interval_estimate(
    func: Callable[..., np.ndarray],
    *scores: np.ndarray,
    reps: int = DEFAULT_REPS,
    seed: int = BOOTSTRAP_SEED,
    task_bootstrap: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """``func(*scores)`` and its 95 % percentile interval under rliable's stratified bootstrap
    (as :func:`rliable.library.get_interval_estimates`: one score array of shape (runs, tasks,
    ...) resampled by ``StratifiedBootstrap``, the runs within each task and, with
    ``task_bootstrap``, the tasks too; several by ``StratifiedIndependentBootstrap``, each
    resampled on its own), ``reps`` replications, deterministic in ``seed``. Returns (point
    (P,), interval (2, P)); ValueError if either is not finite."""
    library, _ = require_rliable()
    stratified, independent = _bootstraps(library)
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    arrays = [np.asarray(s, dtype=np.float64) for s in scores]
    for a in arrays:
        if a.ndim < 2 or not a.size or not np.isfinite(a).all():
            raise ValueError(f"scores must be finite (runs, tasks, ...) arrays, got {a.shape}")
    with _global_seed(seed):
        point = np.asarray(func(*arrays), dtype=np.float64)
        if len(arrays) == 1:
            bs = stratified(arrays[0], task_bootstrap=task_bootstrap)
        else:
            bs = independent(*arrays)
        ci = np.asarray(bs.conf_int(func, reps=reps, size=0.95, method="percentile"))
    if not (np.isfinite(point).all() and np.isfinite(ci).all()):
        raise ValueError(f"non-finite bootstrap estimate {point} {ci}")
    return point, ci


@dataclass(frozen=True)
class SeedStat:
    """The statistics of one metric of a set of K policies (the training seeds of a recipe)
    on one scenario, with rliable (:func:`across_seeds`).

    iqm, iqm_low, iqm_high: the interquartile mean and its 95 % stratified-bootstrap interval
        (in the metric's unit); poi, poi_low, poi_high: the probability of improvement over the
        baseline (improvement in the metric's direction) and its interval, None where the
        metric has no direction or there is no baseline; verdict: :data:`WON`, :data:`LOST`,
        :data:`TIE` or None; runs: K; episodes: the episodes per run; over: what the intervals
        are over (:data:`OVER_TRAINING` or :data:`OVER_EPISODES`).
    """

    iqm: float
    iqm_low: float
    iqm_high: float
    poi: float | None
    poi_low: float | None
    poi_high: float | None
    verdict: str | None
    runs: int
    episodes: int
    over: str

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def verdict(poi_low: float, poi_high: float) -> str:
    """:data:`WON` if ``poi_low`` > 0.5, :data:`LOST` if ``poi_high`` < 0.5, else :data:`TIE`."""
    if poi_low > 0.5:
        return WON
    if poi_high < 0.5:
        return LOST
    return TIE


def iqm(scores: np.ndarray) -> float:
    """:func:`rliable.metrics.aggregate_iqm` (``scipy.stats.trim_mean(scores, 0.25,
    axis=None)``) in numpy: the mean of the sorted scores without ``int(0.25 n)`` at each
    end. The bootstrap evaluates it on every resample (scipy's call costs about 1 ms there);
    :func:`across_seeds` checks it against rliable's on the data itself."""
    x = np.sort(np.asarray(scores, dtype=np.float64), axis=None)
    cut = int(0.25 * x.size)
    return float(x[cut : x.size - cut].mean())


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """:func:`rliable.metrics.probability_of_improvement` in numpy: per task (column) the
    Mann-Whitney statistic U / (n m) = P(x > y) + P(x = y) / 2 over the pairs of runs, 0.5
    where both columns are equal, averaged over the tasks. The bootstrap evaluates it on every
    resample (scipy's ``mannwhitneyu`` costs about 5 ms there); :func:`across_seeds` checks it
    against rliable's on the data itself."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    gt = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    p = gt + 0.5 * eq
    if x.shape == y.shape:  # rliable's np.array_equal of the two columns
        p = np.where(np.all(x == y, axis=0), 0.5, p)
    return float(p.mean())


def _same(ours: float, theirs: float, what: str) -> None:
    """Our evaluation of a statistic equals rliable's on the data (else RuntimeError)."""
    if not math.isclose(ours, float(theirs), rel_tol=1e-9, abs_tol=1e-12):
        raise RuntimeError(f"{what}: {ours} here, {float(theirs)} by rliable")


def across_seeds(
    x: np.ndarray,
    baseline: np.ndarray | None,
    direction: str | None,
    *,
    reps: int = DEFAULT_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> SeedStat:
    """IQM and probability of improvement of a set of K policies with rliable.

    x: (K, n) finite episode values (K training seeds, the same n environment seeds each);
    baseline: (M, n) of the baseline on the same environment seeds (the analytic controller:
    M = 1), or None; direction: "higher"/"lower" is better, or None (IQM only).

    With K > 1 each training seed is one run scored by its mean over the n environment seeds
    (rliable's protocol: runs x one task, the scenario), and the baseline's runs likewise; the
    intervals are over the training seeds (:data:`OVER_TRAINING`). With K = 1 the n episodes
    are the runs and the intervals are over the environment seeds only
    (:data:`OVER_EPISODES`). IQM: :func:`rliable.metrics.aggregate_iqm`; probability of
    improvement: :func:`rliable.metrics.probability_of_improvement` of the scores signed so
    that larger is better (ties count one half); intervals :func:`interval_estimate`.
    """
    _, metrics = require_rliable()
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or not x.size:
        raise ValueError(f"x must be a (K, n) matrix, got shape {x.shape}")
    K, n = x.shape
    (point,), ((lo,), (hi,)) = interval_estimate(
        lambda s: np.array([iqm(s)]), x, reps=reps, seed=seed, task_bootstrap=True
    )
    _same(point, metrics.aggregate_iqm(x), "IQM")
    poi = poi_lo = poi_hi = call = None
    if direction is not None and baseline is not None:
        if direction not in ("higher", "lower"):
            raise ValueError(f"direction must be 'higher', 'lower' or None, got {direction!r}")
        base = np.asarray(baseline, dtype=np.float64)
        if base.ndim != 2 or base.shape[1] != n or base.shape[0] not in (1, K):
            raise ValueError(
                f"baseline must be (1, {n}) or ({K}, {n}) like x's {x.shape}, got {base.shape}"
            )
        sign = 1.0 if direction == "higher" else -1.0
        a, b = sign * x, sign * base
        z = np.stack([a, np.repeat(b, K // b.shape[0], axis=0)], axis=-1)  # (K, n, 2)
        (poi,), ((poi_lo,), (poi_hi,)) = interval_estimate(
            lambda s: np.array([probability_of_improvement(s[..., 0], s[..., 1])]),
            z,
            reps=reps,
            seed=seed,
            task_bootstrap=True,
        )
        _same(poi, metrics.probability_of_improvement(a, b), "probability of improvement")
        call = verdict(poi_lo, poi_hi)
    return SeedStat(
        float(point), float(lo), float(hi),
        None if poi is None else float(poi),
        None if poi_lo is None else float(poi_lo),
        None if poi_hi is None else float(poi_hi),
        call, K, n, OVER_TRAINING if K > 1 else OVER_EPISODES,
    )  # fmt: skip


def performance_profiles(
    scores: Mapping[str, np.ndarray],
    taus: np.ndarray,
    direction: str,
    *,
    reps: int = DEFAULT_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Score-distribution performance profiles (rliable, Agarwal et al. 2021) of (runs, tasks)
    episode matrices (training seeds x environment seeds; both resampled for the intervals):
    per threshold tau the fraction of episodes better than tau (score > tau
    for "higher", < tau for "lower": :func:`rliable.library.score_distributions` of the
    signed scores), with the 95 % interval of :func:`interval_estimate` (each resample counted
    in numpy, checked against rliable's on the data). Returns (profiles {name: (T,)},
    intervals {name: (2, T)})."""
    library, _ = require_rliable()
    sign = {"higher": 1.0, "lower": -1.0}[direction]
    taus = np.asarray(taus, dtype=np.float64)

    def better(s: np.ndarray) -> np.ndarray:
        return (sign * s.reshape(1, -1) > sign * taus[:, None]).mean(axis=1)

    profiles, cis = {}, {}
    for name, x in scores.items():
        x = np.asarray(x, dtype=np.float64)
        profiles[name], cis[name] = interval_estimate(
            better, x, reps=reps, seed=seed, task_bootstrap=True
        )
        theirs = np.asarray(library.score_distributions(sign * x, sign * taus))
        if not np.allclose(profiles[name], theirs, rtol=0, atol=1e-12):
            raise RuntimeError(f"performance profile of {name}: differs from rliable's")
    return profiles, cis
