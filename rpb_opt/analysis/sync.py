"""Synchronisation metrics of a hybrid test and spectral checks.

J1-J3 follow the real-time hybrid simulation benchmark of Silva et al., "Benchmark control
problem for real-time hybrid simulation", Mech. Syst. Signal Process. 135 (2020) 106381:
J1 the time delay between reference and measured signal (lag of the peak of the
per-lag normalised cross-correlation), J2 the normalised RMS tracking error and J3 the
normalised peak tracking error, both in percent. Here the reference is the numerical output
z_N and the measurement z_P.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class SyncMetrics:
    J1_delay_s: float
    J2_rms_error_pct: float
    J3_peak_error_pct: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def lagged_correlation(
    reference: np.ndarray, measured: np.ndarray, max_lag: int
) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation coefficient of ``measured[n + k]`` with ``reference[n]`` for every
    lag ``|k| <= max_lag``, each over its own overlap (means and variances of the overlapping
    samples only). Unlike the raw cross-correlation, whose sum over ``N - |k|`` samples tapers
    towards large lags and so pulls its peak towards lag 0, the coefficient has no bias
    towards any lag. Returns (lags, coefficients); FFT correlation plus cumulative sums."""
    import scipy.signal  # (~0.5 s with scipy.stats: only where it is used)

    x = np.asarray(reference, float)
    y = np.asarray(measured, float)
    nx, ny = len(x), len(y)
    # remove the global means first (numerically better; the per-overlap means follow)
    x = x - x.mean()
    y = y - y.mean()
    c = scipy.signal.correlate(y, x, mode="full", method="fft")
    lags = scipy.signal.correlation_lags(ny, nx, mode="full")
    keep = np.abs(lags) <= max_lag
    c, lags = c[keep], lags[keep]
    # overlap of lag k: x[n], y[n + k] for max(0, -k) <= n < min(nx, ny - k)
    lo = np.maximum(0, -lags)
    hi = np.minimum(nx, ny - lags)
    n = (hi - lo).astype(float)
    cx, cxx = np.concatenate([[0.0], np.cumsum(x)]), np.concatenate([[0.0], np.cumsum(x * x)])
    cy, cyy = np.concatenate([[0.0], np.cumsum(y)]), np.concatenate([[0.0], np.cumsum(y * y)])
    sx, sxx = cx[hi] - cx[lo], cxx[hi] - cxx[lo]
    sy, syy = cy[hi + lags] - cy[lo + lags], cyy[hi + lags] - cyy[lo + lags]
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = c - sx * sy / n
        var = (sxx - sx * sx / n) * (syy - sy * sy / n)
        r = np.where((n > 1) & (var > 0), cov / np.sqrt(np.maximum(var, 0.0)), 0.0)
    return lags, r


def time_delay(reference: np.ndarray, measured: np.ndarray, dt: float, max_lag_s: float = 0.5):
    """J1: lag (s) of the peak of the per-lag normalised (Pearson) cross-correlation
    (:func:`lagged_correlation`); positive when ``measured`` lags.

    Lags are searched up to ``max_lag_s`` and at most half the record, so that every
    coefficient rests on an overlap of at least half the samples. Refined to sub-sample
    resolution by a parabola through the peak and its neighbours."""
    n = min(len(reference), len(measured))
    max_lag = min(int(round(max_lag_s / dt)), n // 2)
    lags, c = lagged_correlation(reference, measured, max_lag)
    k = int(np.argmax(c))
    frac = 0.0
    if 0 < k < len(c) - 1:
        a, b, d = c[k - 1], c[k], c[k + 1]
        den = a - 2 * b + d
        frac = 0.5 * (a - d) / den if den != 0 else 0.0
    return float((lags[k] + frac) * dt)


def rms_error_pct(z_N: np.ndarray, z_P: np.ndarray) -> float:
    """J2 alone (without the correlation of J1)."""
    return float(100.0 * np.sqrt(np.sum((z_P - z_N) ** 2) / np.sum(z_N**2)))


def sync_metrics(z_N: np.ndarray, z_P: np.ndarray, dt: float) -> SyncMetrics:
    err = z_P - z_N
    J2 = rms_error_pct(z_N, z_P)
    J3 = 100.0 * np.max(np.abs(err)) / np.max(np.abs(z_N))
    return SyncMetrics(time_delay(z_N, z_P, dt), float(J2), float(J3))


def psd(x: np.ndarray, dt: float, seg_s: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch PSD (Hann window, 50 % overlap)."""
    import scipy.signal

    nper = min(len(x), int(round(seg_s / dt)))
    return scipy.signal.welch(x, fs=1.0 / dt, nperseg=nper, axis=0)


@dataclass(frozen=True)
class SpectralPeak:
    frequency_hz: float
    level_db: float  # PSD level relative to the mean in-band PSD
    excess_db: float | None  # above the reference PSD, when one is given


def spurious_peaks(
    f: np.ndarray,
    p: np.ndarray,
    band_hz: tuple[float, float],
    reference: np.ndarray | None = None,
    prominence_db: float = 10.0,
    min_level_db: float = -40.0,
    min_excess_db: float = 6.0,
    f_max: float | None = None,
) -> list[SpectralPeak]:
    """Peaks of a PSD above the excitation band, up to ``f_max`` (default 10 times its upper
    edge): what Fig. 4(b) of the paper showed.

    A peak counts when it stands ``prominence_db`` above its surroundings, lies no more
    than ``-min_level_db`` below the mean in-band level and, if a ``reference`` PSD (e.g. of
    the emulated system under the same excitation) is given, exceeds it by ``min_excess_db``.
    """
    import scipy.signal

    inband = (f >= band_hz[0]) & (f <= band_hz[1])
    base = np.mean(p[inband]) if np.any(inband) else np.max(p)
    db = 10 * np.log10(np.maximum(p, 1e-300) / base)
    # prominences (over the whole PSD, as find_peaks(prominence=...) computes them) only of
    # the local maxima in the window: the same peaks at a fraction of the cost
    idx, _ = scipy.signal.find_peaks(db)
    f_hi = f_max if f_max is not None else 10 * band_hz[1]
    idx = idx[(f[idx] > band_hz[1]) & (f[idx] <= f_hi)]
    if idx.size:
        idx = idx[scipy.signal.peak_prominences(db, idx)[0] >= prominence_db]
    out = []
    for i in idx:
        fi = f[i]
        if db[i] < min_level_db:
            continue
        excess = None
        if reference is not None:
            excess = float(10 * np.log10(p[i] / max(reference[i], 1e-300)))
            if excess < min_excess_db:
                continue
        out.append(SpectralPeak(float(fi), float(db[i]), excess))
    return out
