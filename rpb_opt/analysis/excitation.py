"""Random track excitation: r' with a flat velocity spectrum over a band (section 3.3).

The excitation is white noise through a Butterworth band-pass filter, realised as a
cascade of second-order sections (well conditioned at low band edges) and scaled so
that r' has the requested RMS. The same filter serves the time simulation and the
Lyapunov variance calculation, so the two describe one random process.
"""

from __future__ import annotations

import numpy as np

from rpb_opt.linalg import dlyap_doubling
from rpb_opt.models.statespace import StateSpace


def sos_to_ss(sos: np.ndarray, dt: float | None) -> StateSpace:
    """Series connection of second-order sections as one state-space system."""
    import scipy.signal  # (~0.5 s with scipy.stats: only where a filter is designed)

    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = np.ones((1, 1))
    for sec in sos:
        b, a = sec[:3], sec[3:]
        g = float(np.max(np.abs(b)))  # keep tiny section gains out of tf2ss's zero stripping
        a_, b_, c_, d_ = scipy.signal.tf2ss(np.trim_zeros(b / g, "f"), a)
        c_, d_ = c_ * g, d_ * g
        # new section fed by the previous output y = C x + D u
        n0, n1 = A.shape[0], a_.shape[0]
        A = np.block([[A, np.zeros((n0, n1))], [b_ @ C, a_]])
        B = np.vstack([B, b_ @ D])
        C = np.hstack([d_ @ C, c_])
        D = d_ @ D
    return StateSpace(A, B, C, D, ("w",), ("r_dot",), dt)


def input_normal(f: StateSpace) -> StateSpace:
    """The same filter in input-normal coordinates (state covariance = I under unit white
    input): the companion forms of low-frequency sections have state variances of order 1e9,
    which would swamp a loop's states in a Lyapunov equation. Two passes refine the factor."""
    A, B, C = f.A, f.B, f.C
    for _ in range(2):
        X = dlyap_doubling(A, B @ B.T)
        Lc = np.linalg.cholesky(0.5 * (X + X.T))
        A, B, C = np.linalg.solve(Lc, A @ Lc), np.linalg.solve(Lc, B), C @ Lc
    return StateSpace(A, B, C, f.D, f.inputs, f.outputs, f.dt)


def _rms(f: StateSpace) -> float:
    X = dlyap_doubling(f.A, f.B @ f.B.T)
    return float(np.sqrt((f.C @ X @ f.C.T + f.D @ f.D.T)[0, 0]))


def excitation_filter(
    band_hz: tuple[float, float], order: int, rms: float, dt: float
) -> StateSpace:
    """Discrete filter from unit-variance white noise w[k] to r'[k] with RMS ``rms``."""
    import scipy.signal

    sos = scipy.signal.butter(order, band_hz, btype="bandpass", fs=1.0 / dt, output="sos")
    f = input_normal(sos_to_ss(sos, dt))
    k = rms / _rms(f)
    return StateSpace(f.A, f.B, f.C * k, f.D * k, f.inputs, f.outputs, dt)


def displacement_and_velocity_filters(
    band_hz: tuple[float, float], order: int, rms_velocity: float, dt: float
) -> tuple[StateSpace, StateSpace]:
    """The velocity filter of :func:`excitation_filter` and the filter of its exactly
    integrated displacement, y[k+1] = y[k] + dt v[k]: dt/(z - 1) times the band-pass, whose
    zero at z = 1 cancels the integrator's pole (so the displacement is stationary)."""
    import scipy.signal

    v = excitation_filter(band_hz, order, rms_velocity, dt)
    sos = scipy.signal.butter(order, band_hz, btype="bandpass", fs=1.0 / dt, output="sos")
    scale = rms_velocity / _rms(input_normal(sos_to_ss(sos, dt)))
    sos = sos.copy()
    for i, sec in enumerate(sos):  # divide one section's numerator by (z - 1)
        q, r = np.polydiv(sec[:3], [1.0, -1.0])
        if abs(r[-1]) <= 1e-9 * np.max(np.abs(sec[:3])):
            sos[i, :3] = np.r_[0.0, q] * dt
            break
    else:
        raise ValueError("band-pass filter without a zero at z = 1")
    f = input_normal(sos_to_ss(sos, dt))
    y = StateSpace(f.A, f.B, f.C * scale, f.D * scale, ("w",), ("y",), dt)
    return y, v


def white_noise(n: int, n_ch: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, n_ch))
