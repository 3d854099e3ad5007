"""Action-generation latency: how long the on-board computer takes to turn a NavState into a command.

The closed loop (``twin.loop``) applies a command only after its latency has passed; a latency
above the policy period is a deadline miss. A ``LatencyModel`` gives the latency of one action,
either measured live (the wall-clock of this machine's ``act`` call) or drawn from a named device
profile, seeded per (seed, episode, step) so that a run is reproducible.

Profiles
--------
``zero``
    No latency: the command acts at the instant the state was observed (the kinematic world's
    assumption).
``jetson-agx-orin``
    The paper's robot computer (Jetson AGX Orin). The paper reports the time to generate one
    action: 100-step teacher 0.28 s mean / 0.41 s max, its 4-evaluation student (Gaussian prior +
    3 flow steps) 0.011 s mean / 0.026 s max. The two means lie on a line through the origin
    (0.28 / 100 = 2.80 ms, 0.011 / 4 = 2.75 ms per evaluation; a free intercept fits -0.2 ms), so
    the profile charges a fixed time per network evaluation, with no per-call overhead:

        latency = nfe * t_eval * Z + D * B

    ``Z`` a log-normal factor with mean 1 (per-call clock and scheduling variation, common to all
    evaluations of the call), ``B`` a rare spike (probability ``spike_probability``, e.g. an OS
    interrupt) of ``D`` seconds. ``t_eval``, the log-normal sigma and ``D`` are solved (scipy) so
    that the profile's mean at nfe 100 is 0.280 s and its 99.9th percentile (our reading of the
    paper's "maximum") is 0.410 s at nfe 100 and 0.026 s at nfe 4; its mean at nfe 4 is then
    0.0113 s (the paper's 0.011 to its rounding). Relative to this machine: one evaluation of the
    teacher's denoiser at batch 1 on one core here takes ``HOST_TIME_PER_EVAL_S`` (0.0745 ms,
    measured with ``calibrate_host``: median act() time at nfe 100 minus nfe 4, over 96), so the
    Jetson is modelled as ``JETSON_SCALE`` = t_eval / HOST_TIME_PER_EVAL_S (about 37.5) times this
    machine's time per network evaluation; the per-call overhead this machine pays (0.63 ms of
    Python and state encoding) is not charged, as the paper's numbers show none. Policies are
    charged by their ``nfe`` attribute: a student's network evaluation is assumed to cost what the
    teacher's does (at batch 1 on a GPU each evaluation is a handful of kernel launches, whatever
    the few-thousand-parameter network does); analytic policies (nfe 0) are charged nothing.
``live``
    The wall-clock of the ``act`` call on this machine, as measured (not reproducible).
``fixed``
    The same latency ``fixed_s`` for every action (what-if studies: "a 0.3 s computer"); on the
    command line ``fixed:0.3``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from twin.validation import require_choice, require_in_range, require_non_negative

#: The paper's action-generation times on the Jetson AGX Orin (s): (nfe, mean, max).
PAPER_TIMES = ((100, 0.28, 0.41), (4, 0.011, 0.026))
#: Our reading of the paper's "max": this quantile of the profile's distribution.
MAX_QUANTILE = 0.999
#: This machine (2-core Xeon, one core, torch 2.13 CPU): teacher denoiser time per evaluation at batch 1 (s),
#: (8.08 ms at nfe 100 - 0.93 ms at nfe 4) / 96, measured by calibrate_host() on 2026-12-15.
HOST_TIME_PER_EVAL_S = 0.0745e-3
#: Random stream of the latency draws (see LatencyModel.draw).
STREAM_LATENCY = 7

PROFILES = ("zero", "jetson-agx-orin", "live", "fixed")


@dataclass(frozen=True, kw_only=True)
class DeviceProfile:
    """latency = nfe * time_per_eval_s * Z + spike_s * B, Z log-normal (mean 1, sigma), B ~ Bernoulli(p)."""

    name: str
    time_per_eval_s: float
    lognormal_sigma: float
    spike_s: float
    spike_probability: float

    def __post_init__(self) -> None:
        require_non_negative(self, "time_per_eval_s", "lognormal_sigma", "spike_s")
        require_in_range(self, "spike_probability", 0.0, 1.0, high_open=True)

    def mean_s(self, nfe: int) -> float:
        return nfe * self.time_per_eval_s + self.spike_probability * self.spike_s

    def quantile_s(self, nfe: int, q: float) -> float:
        """The q-quantile of the latency at `nfe` evaluations (exact, from the mixture's CDF)."""
        from scipy.optimize import brentq
        from scipy.stats import norm

        m, s, d, p = nfe * self.time_per_eval_s, self.lognormal_sigma, self.spike_s, self.spike_probability
        if m == 0.0:
            return d if q > 1.0 - p else 0.0

        def lognorm_cdf(x: float) -> float:
            return float(norm.cdf((math.log(x / m) + s * s / 2.0) / s)) if x > 0 else 0.0

        def cdf(x: float) -> float:
            return (1.0 - p) * lognorm_cdf(x) + p * lognorm_cdf(x - d)

        return float(brentq(lambda x: cdf(x) - q, 1e-12, 100.0 * (m + d) + 1.0, xtol=1e-12))

    def sample(self, nfe: int, rng: np.random.Generator) -> float:
        z = math.exp(self.lognormal_sigma * float(rng.standard_normal()) - self.lognormal_sigma**2 / 2.0)
        spike = self.spike_s if float(rng.random()) < self.spike_probability else 0.0
        return nfe * self.time_per_eval_s * z + spike


@lru_cache(maxsize=1)
def jetson_agx_orin() -> DeviceProfile:
    """The Jetson AGX Orin profile, solved from the paper's figures (see the module docstring)."""
    from scipy.optimize import fsolve

    (n_t, mean_t, max_t), (n_s, _mean_s, max_s) = PAPER_TIMES
    p = 0.005

    def profile(v) -> DeviceProfile:
        sigma, spike = abs(float(v[0])), abs(float(v[1]))
        per_eval = (mean_t - p * spike) / n_t  # the teacher's mean exactly
        return DeviceProfile(name="jetson-agx-orin", time_per_eval_s=per_eval, lognormal_sigma=sigma,
                             spike_s=spike, spike_probability=p)

    def residual(v):
        prof = profile(v)
        return [prof.quantile_s(n_t, MAX_QUANTILE) - max_t, prof.quantile_s(n_s, MAX_QUANTILE) - max_s]

    return profile(fsolve(residual, [0.12, 0.015], xtol=1e-12))


def host_scale(profile: DeviceProfile) -> float:
    """How many times this machine's time per network evaluation the profile charges."""
    return profile.time_per_eval_s / HOST_TIME_PER_EVAL_S


@dataclass(frozen=True, kw_only=True)
class LatencyModel:
    """Latency of each action: ``profile`` is 'zero', 'live', 'fixed' (``fixed_s``) or a device profile (PROFILES)."""

    profile: str = "zero"
    #: The latency of every action with profile 'fixed', s.
    fixed_s: float = 0.0

    def __post_init__(self) -> None:
        require_choice(self, "profile", tuple(PROFILES))
        require_non_negative(self, "fixed_s")
        if self.fixed_s and self.profile != "fixed":
            raise ValueError(f"LatencyModel.fixed_s={self.fixed_s} needs profile 'fixed', got {self.profile!r}")

    @classmethod
    def parse(cls, text: str) -> LatencyModel:
        """'zero', 'live', 'jetson-agx-orin' or 'fixed:SECONDS' (the command line's --device-profile)."""
        name, _, value = text.partition(":")
        if name == "fixed":
            try:
                seconds = float(value)
            except ValueError:
                raise ValueError(f"device profile 'fixed:SECONDS' needs a number of seconds, got {text!r}") from None
            return cls(profile="fixed", fixed_s=seconds)
        if value:
            raise ValueError(f"device profile {text!r}: only 'fixed' takes a value (fixed:SECONDS)")
        return cls(profile=name)

    @property
    def reproducible(self) -> bool:
        return self.profile != "live"

    def device(self) -> DeviceProfile | None:
        return jetson_agx_orin() if self.profile == "jetson-agx-orin" else None

    def draw(self, nfe: int, measured_s: float, seed: int, episode: int, step: int) -> float:
        """Latency (s) of the action of policy step `step` of episode `episode` of `seed`.

        `measured_s` is the wall-clock of the act() call here (used by 'live' only); the device
        profile's draw comes from its own stream keyed by (seed, episode, step), so it does not
        depend on anything else the run draws.
        """
        if self.profile == "zero":
            return 0.0
        if self.profile == "live":
            return float(measured_s)
        if self.profile == "fixed":
            return float(self.fixed_s)
        rng = np.random.default_rng([STREAM_LATENCY, int(seed) % 2**64, int(episode), int(step)])
        return self.device().sample(int(nfe), rng)


def calibrate_host(make_teacher, state, *, repeats: int = 50) -> dict:
    """Measure this machine's teacher time per network evaluation (batch 1): median act() at nfe 100 and 4.

    `make_teacher(nfe)` builds the teacher; `state` is a batch-1 NavState. Returns the medians and
    their difference over 96 (the value recorded in HOST_TIME_PER_EVAL_S).
    """
    medians = {}
    for nfe in (100, 4):
        policy = make_teacher(nfe)
        rng = np.random.default_rng(0)
        for _ in range(5):
            policy.act(state, generator=rng)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            policy.act(state, generator=rng)
            times.append(time.perf_counter() - t0)
        medians[nfe] = float(np.median(times))
    per_eval = (medians[100] - medians[4]) / 96.0
    return {"act_median_s_nfe100": medians[100], "act_median_s_nfe4": medians[4], "time_per_eval_s": per_eval,
            "overhead_s": medians[4] - 4 * per_eval}
