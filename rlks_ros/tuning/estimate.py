"""A person's mean gait at the current impedance, estimated from the strides walked there.

A person's strides vary: the features of one gait cycle are the person's mean gait plus that
stride's variation. `GaitEstimate` keeps the cycles walked at the current impedance (a *segment*;
`new_segment` when the impedance changes) and gives, per phase and feature,

- the mean error (with ``clip``, a Huber mean instead: residuals from the median beyond ``clip`` x
  the stride SD count as that far, no farther);
- the stride SD at the current impedance: the segment's own spread (``n - 1`` degrees of freedom)
  with a prior of ``prior_dof`` degrees of freedom at the spread pooled over every segment so far,
  never more than a typical person's ``prior_sd`` (the spread depends on the impedance: far from
  the target a subject's strides can switch between gait patterns, and that spread says nothing of
  a good impedance); at a segment's first cycle the pooled spread itself;
- the standard error of the mean, SD / sqrt(n), and the Student-t quantile of its degrees of
  freedom (`quantile`), so that a few cycles' spread is not trusted like many cycles'.

`MeanGaitRule` is the success rule about that mean: tuning is done when at least ``min_cycles``
cycles at the current impedance put every feature's mean inside its tolerance with the stated
one-sided confidence (|mean| + t SE < tolerance, t the Student-t quantile at the estimate's degrees
of freedom). `task.SuccessWindow` ("7 of the last 10 cycles in
tolerance") stays the paper's rule; at a realistic stride variation it can hardly ever be met.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri, stdtrit

from rlks_ros.contract import N_PHASES, FeatureSpec

__all__ = ["EstimateConfig", "GaitEstimate", "MeanGait", "MeanGaitRule"]


@dataclass(frozen=True)
class EstimateConfig:
    """Settings of the mean-gait estimate and of the success rule about it."""

    prior_sd: tuple[float, float] = (float(np.deg2rad(1.0)), 0.015)
    """Prior stride SD of (peak angle rad, duration s): about a typical person's."""
    prior_dof: float = 0.5
    """Weight of the prior in degrees of freedom: of ``prior_sd`` in the pooled spread, and of the
    pooled spread in a segment's (each cycle beyond a segment's first adds one)."""
    clip: float | None = None
    """None: the plain mean (the person's mean gait, odd strides and all). A number: a Huber mean,
    residuals from a segment's median beyond this many stride SDs (the segment's robust spread, at
    least the prior spread) counting that far; where a subject's strides switch between gait
    patterns now and then it estimates another location than the mean (on the validation subjects
    2.5 made the model-based tuner slower, median 38 against 31 gait cycles, docs/prosthesis.md)."""
    confidence: float = 0.95
    """One-sided confidence, per feature, that the mean is inside its tolerance (the success rule)."""
    step_confidence: float = 0.95
    """One-sided confidence of the loop's own tests (`tuning.loop.PersonConfig`): a feature outside
    the band it aims for, a step that made the cost worse."""
    min_cycles: int = 3
    """Cycles at the current impedance before the rule may declare success."""
    guard_band: float = 0.3
    """A fraction of each tolerance kept clear of the mean's confidence bound: success needs
    |mean| + t SE < (1 - guard_band) x tolerance (acceptance limits inside the specification, the
    guard band of a conformity test: it covers what the stated SE leaves out, such as strides that
    switch gait patterns too rarely to show in a few cycles). 0.3 was chosen on the validation
    subjects with the coupled F_s fitted on the levels of the source's box design (docs/prosthesis.md);
    the studies made before it had 0.2 (with the source's random walk), and those before that none."""
    duration_band: float | None = None
    """None: ``guard_band`` on every feature. A number: the guard band on the phase durations
    instead (``guard_band`` then on the peak angles alone), scaled by the spread as that is."""
    guard_spread: float | None = 0.5
    """None: the whole guard band always. A number: the band scales with the stride spread seen so
    far (`GaitEstimate.observed_sd`, the prior left out): whole where a feature's observed SD is at
    least this fraction of ``prior_sd``, in proportion below it, none where the strides do not vary
    at all (the deterministic plant: nothing unseen for the band to cover) and whole before a second
    cycle at one impedance has shown any spread. 0.5 was chosen on the validation subjects, at a
    typical variability and at none (docs/prosthesis.md); the studies made before had None."""

    def __post_init__(self) -> None:
        if len(self.prior_sd) != 2 or not all(math.isfinite(v) and v > 0 for v in self.prior_sd):
            raise ValueError(f"EstimateConfig.prior_sd = {self.prior_sd!r} is not allowed: two values > 0")
        if not (math.isfinite(self.prior_dof) and self.prior_dof > 0):
            raise ValueError(f"EstimateConfig.prior_dof = {self.prior_dof!r} is not allowed: > 0")
        if self.clip is not None and not (math.isfinite(self.clip) and self.clip > 0):
            raise ValueError(f"EstimateConfig.clip = {self.clip!r} is not allowed: > 0, or None "
                             "(the plain mean)")
        for name in ("confidence", "step_confidence"):
            if not 0.5 <= getattr(self, name) < 1.0:
                raise ValueError(f"EstimateConfig.{name} = {getattr(self, name)!r} is not allowed: [0.5, 1)")
        if not (math.isfinite(self.guard_band) and 0 <= self.guard_band < 1):
            raise ValueError(f"EstimateConfig.guard_band = {self.guard_band!r} is not allowed: [0, 1)")
        if self.duration_band is not None and not (math.isfinite(self.duration_band)
                                                   and 0 <= self.duration_band < 1):
            raise ValueError(f"EstimateConfig.duration_band = {self.duration_band!r} is not allowed: [0, 1), "
                             "or None (guard_band on the durations too)")
        if self.guard_spread is not None and not (math.isfinite(self.guard_spread) and self.guard_spread > 0):
            raise ValueError(f"EstimateConfig.guard_spread = {self.guard_spread!r} is not allowed: > 0, or "
                             "None (the whole band always)")
        if self.min_cycles < 1:
            raise ValueError(f"EstimateConfig.min_cycles = {self.min_cycles!r} is not allowed: >= 1")

    @property
    def z_step(self) -> float:
        """The one-sided normal quantile of `step_confidence`."""
        return _normal_quantile(self.step_confidence)


@functools.lru_cache(maxsize=64)
def _normal_quantile(confidence: float) -> float:
    return float(ndtri(confidence))


@functools.lru_cache(maxsize=1024)
def _t_quantile(confidence: float, dof: float) -> float:
    """The Student-t quantile: `scipy.special.stdtrit`, the function `scipy.stats.t.ppf` evaluates
    (the same value, without that method's generic argument handling, about 0.2 ms a call). Kept:
    the degrees of freedom are the prior's plus whole cycles (`GaitEstimate.warm_up` fills them)."""
    return float(stdtrit(dof, confidence))


@dataclass(frozen=True)
class MeanGait:
    """What the estimate says after a cycle: the mean errors at the impedance walked, their standard
    errors (both (4, 2) [rad, s]) and the cycles walked there."""

    mean: np.ndarray
    se: np.ndarray
    cycles: int


class GaitEstimate:
    """The mean gait at the current impedance (module docstring); errors are (4, 2) [rad, s]."""

    def __init__(self, config: EstimateConfig | None = None) -> None:
        self.config = config or EstimateConfig()
        prior = np.tile(np.asarray(self.config.prior_sd, dtype=np.float64), (N_PHASES, 1))
        self._typical_var = prior**2
        self._ss = self.config.prior_dof * prior**2  # pooled sum of squares, prior included
        self._dof = float(self.config.prior_dof)
        self._rows = np.empty((16, N_PHASES, 2))  # the segment's cycles, rows [0, n)
        self._n = 0
        self.version = 0
        """Counts the changes (a cycle added, a new segment): equal versions, equal estimates."""
        self._stats: tuple[np.ndarray, np.ndarray] | None = None  # the segment's centre and sum of squares
        self._sd: np.ndarray | None = None
        self._se: np.ndarray | None = None
        self._snap: MeanGait | None = None

    @property
    def n(self) -> int:
        """Cycles at the current impedance."""
        return self._n

    def add(self, errors: np.ndarray) -> None:
        if self._n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        self._rows[self._n] = np.asarray(errors, dtype=np.float64).reshape(N_PHASES, 2)
        self._n += 1
        self._changed()

    def _changed(self) -> None:
        """A cycle added or a new segment: a new `version`, nothing remembered of the last."""
        self.version += 1
        self._stats = self._sd = self._se = self._snap = None

    def _segment_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """The segment's (robust) mean and its sum of squared residuals about it, computed once per
        cycle added (the loop asks for them several times a decision)."""
        if self._stats is None:
            seg = self._rows[:self._n]
            centre = self._robust_mean(seg)
            self._stats = centre, ((seg - centre) ** 2).sum(axis=0)
        return self._stats

    def _with_segment(self) -> tuple[np.ndarray, float]:
        """The pooled sum of squares and degrees of freedom with the current segment's added."""
        if self._n < 2:
            return self._ss, self._dof
        return self._ss + self._segment_stats()[1], self._dof + self._n - 1

    def new_segment(self) -> None:
        """The impedance changes: the cycles so far go into the pooled stride SD only."""
        self._ss, self._dof = self._with_segment()
        self._n = 0
        self._changed()

    def pooled_sd(self) -> np.ndarray:
        """(4, 2) stride SD pooled over every segment, the current one included (with the prior)."""
        ss, dof = self._with_segment()
        return np.sqrt(ss / dof)

    def observed_sd(self) -> np.ndarray | None:
        """(4, 2) stride SD pooled over every segment, the current one included, without the prior:
        the spread the strides have shown (None before any segment of two cycles)."""
        ss, dof = self._with_segment()
        k = self.config.prior_dof
        if dof <= k:
            return None
        return np.sqrt(np.maximum(ss - k * self._typical_var, 0.0) / (dof - k))

    def _prior_var(self) -> np.ndarray:
        return np.minimum(self._ss / self._dof, self._typical_var)

    @property
    def dof(self) -> float:
        """Degrees of freedom of `sd` (of the pooled spread at a segment's first cycle)."""
        n = self._n
        return self.config.prior_dof + n - 1 if n > 1 else self._dof

    def sd(self) -> np.ndarray:
        """(4, 2) stride SD at the current impedance (module docstring)."""
        if self._sd is None:
            n = self._n
            if n < 2:
                self._sd = np.sqrt(self._ss / self._dof)
            else:
                k = self.config.prior_dof
                self._sd = np.sqrt((k * self._prior_var() + self._segment_stats()[1]) / (k + n - 1))
        return self._sd.copy()

    def warm_up(self, confidence: float, cycles: int = 256) -> None:
        """Compute the quantiles of ``confidence`` for segments of up to ``cycles`` cycles ahead (a
        cold call costs tens of microseconds beside the plant; 1-2 ms for all)."""
        for n in range(2, cycles + 1):
            _t_quantile(confidence, self.config.prior_dof + n - 1)

    def quantile(self, confidence: float) -> float:
        """The one-sided Student-t quantile of ``confidence`` at `dof`."""
        return _t_quantile(confidence, self.dof)

    def _robust_mean(self, seg: np.ndarray) -> np.ndarray:
        if self.config.clip is None or len(seg) < 3:
            return seg.mean(axis=0)
        med = np.median(seg, axis=0)
        mad_sd = 1.4826 * np.median(np.abs(seg - med), axis=0)  # robust to the odd stride itself
        scale = self.config.clip * np.sqrt(np.maximum(self._prior_var(), mad_sd**2))
        return med + np.mean(np.clip(seg - med, -scale, scale), axis=0)

    def mean(self) -> np.ndarray:
        """(4, 2) mean error at the current impedance (ValueError without a cycle)."""
        if not self._n:
            raise ValueError("no cycle at the current impedance yet")
        return self._segment_stats()[0].copy()

    def snapshot(self) -> MeanGait | None:
        """The mean, its standard error and the cycles at the current impedance (None: no cycle);
        one read-only object per `version`."""
        if not self._n:
            return None
        if self._snap is None:
            mean, se = self.mean(), self.se()
            mean.flags.writeable = se.flags.writeable = False
            self._snap = MeanGait(mean, se, self._n)
        return self._snap

    def se(self) -> np.ndarray:
        """(4, 2) standard error of `mean`."""
        if not self._n:
            raise ValueError("no cycle at the current impedance yet")
        if self._se is None:
            self._se = self.sd() / math.sqrt(self._n)
        return self._se.copy()


class MeanGaitRule:
    """Success when the mean gait at the current impedance is within tolerance with the stated
    confidence (module docstring)."""

    def __init__(self, spec: FeatureSpec, config: EstimateConfig | None = None) -> None:
        self.spec = spec
        self.config = config or EstimateConfig()
        c = self.config
        self.band = np.tile([c.guard_band, c.guard_band if c.duration_band is None else c.duration_band],
                            (spec.tolerances.shape[0], 1))
        """(4, 2) the whole guard band of each feature (`EstimateConfig.guard_band`, ``duration_band``)."""
        self.limit = spec.tolerances * (1.0 - self.band)
        """(4, 2) acceptance limits with the whole guard band: the tolerances less the band."""
        self._spread = (None if c.guard_spread is None or not self.band.any() else
                        c.guard_spread * np.asarray(c.prior_sd, dtype=np.float64))

    def limit_for(self, estimate: GaitEstimate) -> np.ndarray:
        """(4, 2) acceptance limits for this estimate: `limit`, or with ``guard_spread`` the band
        scaled by the strides' observed spread (`EstimateConfig.guard_spread`)."""
        if self._spread is None:
            return self.limit
        seen = estimate.observed_sd()
        if seen is None:
            return self.limit
        scale = np.minimum(1.0, seen / self._spread)
        return self.spec.tolerances * (1.0 - self.band * scale)

    def margin(self, estimate: GaitEstimate) -> np.ndarray:
        """(4, 2) limit - (|mean| + t SE): positive where the feature is confidently in."""
        t = estimate.quantile(self.config.confidence)
        return self.limit_for(estimate) - (np.abs(estimate.mean()) + t * estimate.se())

    def success(self, estimate: GaitEstimate) -> bool:
        return estimate.n >= self.config.min_cycles and bool((self.margin(estimate) > 0).all())

    def describe(self) -> str:
        c = self.config
        band = (f" (less a guard band of {c.guard_band:.0%}" if c.duration_band is None else
                f" (less a guard band of {c.guard_band:.0%} on peaks, {c.duration_band:.0%} on durations"
                ) if self.band.any() else ""
        if band:
            band += (f", less where the strides vary less than {c.guard_spread:g} x a typical "
                     "person's)" if c.guard_spread is not None else ")")
        return (f"the mean gait over at least {c.min_cycles} cycles at the impedance within tolerance"
                f"{band} with {c.confidence:.0%} confidence per feature")
