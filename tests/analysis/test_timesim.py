"""The fast time simulation against scipy.signal.dlsim on the loops the project simulates:
the sampled DSS rig loop, the DSS-controlled RPB and both hybrid schemes, each with its
excitation filter in series and sensor noise on its inputs."""

import os

import numpy as np
import pytest
import scipy.signal

from rpb_opt.analysis.excitation import excitation_filter, white_noise
from rpb_opt.analysis.rig import build_loops
from rpb_opt.analysis.rpb import rpb_loops
from rpb_opt.analysis.timesim import compiled_kernel_available, simulate_discrete
from rpb_opt.analysis.variance import series_input
from rpb_opt.config.rpb import load_rpb_config
from rpb_opt.controllers.hybrid import design_hybrid, rpb_hybrid_loop, sampled_hybrid_loop
from rpb_opt.families.rpb import roller_excitation, rpb_setup
from rpb_opt.linalg import zoh
from rpb_opt.models.rpb import TRACK_INPUTS
from rpb_opt.models.statespace import StateSpace

METHODS = ("c", "blocks")


def _rel_error(y: np.ndarray, ref: np.ndarray) -> float:
    """Largest error of any output relative to that output's largest magnitude."""
    scale = np.abs(ref).max(axis=0)
    live = scale > 0
    assert np.all(np.abs(y[:, ~live]) == 0)
    return float(np.max(np.abs(y - ref)[:, live] / scale[live]))


def _check(sys: StateSpace, u: np.ndarray, x0=None, tol=1e-10) -> None:
    """Both methods against dlsim; the compiled one alone and with the page-faulting
    thread, which must give the same outputs to the bit."""
    x0v = np.zeros(sys.n) if x0 is None else x0
    ref = scipy.signal.dlsim((sys.A, sys.B, sys.C, sys.D, sys.dt), u, x0=x0v)[1]
    for method in METHODS:
        y = simulate_discrete(sys.A, sys.B, sys.C, sys.D, u, x0, method=method, threads=1)
        assert y.shape == ref.shape
        assert _rel_error(y, ref) < tol, method
        if method == "c":
            y2 = simulate_discrete(sys.A, sys.B, sys.C, sys.D, u, x0, method=method, threads=2)
            assert y2.flags.c_contiguous and y2.flags.writeable
            assert np.array_equal(y2, y)


def test_the_compiled_kernel_builds():
    assert compiled_kernel_available()


@pytest.fixture(scope="module")
def rig(case_configs):
    cfg = case_configs[0]
    c, s = cfg.controller, cfg.simulation
    p, q = cfg.design_params(), cfg.plant_params()
    dt = 1.0 / s.sample_rate_hz
    loops = build_loops(
        p,
        q if q != p else None,
        c.poles,
        c.numerical_realisation,
        c.feedforward_states,
        dt,
        s.delay_samples,
    )
    ex = s.excitation
    filt = excitation_filter(ex.band_hz, ex.filter_order, ex.rms_velocity, dt)
    return cfg, loops, filt


def test_rig_dss_loop_with_excitation_filter_and_noise(rig):
    cfg, loops, filt = rig
    aug = series_input(filt, loops.sampled, "r_dot")
    n, m = 100_000, loops.controller.m  # 20 s at 5 kHz
    w = white_noise(n, 1 + 2 * m, 7)
    w[:, 1 : 1 + m] *= 1e-6
    w[:, 1 + m :] *= 2.0
    _check(aug, w)
    _check(filt, w[:, :1])


def test_rig_hybrid_loop(rig):
    cfg, loops, filt = rig
    dt = loops.dt
    hs = sampled_hybrid_loop(loops.plant, design_hybrid(loops.design, 20.0), dt, 1)
    # case 1 is unstable under the hybrid scheme: a short record keeps the growth finite
    n = 20_000
    u = np.zeros((n, hs.B.shape[1]))
    u[:, 0] = simulate_discrete(filt.A, filt.B, filt.C, filt.D, white_noise(n, 1, 3))[:, 0]
    nF = [k for k, name in enumerate(hs.inputs) if name.startswith("n_F")]
    u[:, nF] = white_noise(n, len(nF), 4)
    _check(hs, u)


def test_rpb_dss_and_hybrid_loops(root):
    cfg = load_rpb_config(root / "configs/rpb/rpb_50kmh.yaml", ["simulation.duration_s=12"])
    setup = rpb_setup(cfg)
    V = cfg.speed_kmh * 1 / 3.6
    L = rpb_loops(setup, V)
    exc = roller_excitation(cfg, V, setup.design.value("frame.half_wheelbase"))
    aug = series_input(exc, L.sampled, list(TRACK_INPUTS))
    n = 60_000
    w = white_noise(n, len(aug.inputs), 11)
    w[:, 1:] *= 1e-3
    _check(aug, w)
    hyb = rpb_hybrid_loop(L.plant_physical, setup.plant_lines, cfg.hybrid.crossover_hz)
    Ah, Bh = zoh(hyb.A, hyb.B, exc.dt)
    hd = series_input(
        exc, StateSpace(Ah, Bh, hyb.C, hyb.D, hyb.inputs, hyb.outputs, exc.dt), list(TRACK_INPUTS)
    )
    _check(hd, white_noise(n, len(hd.inputs), 12))


def test_initial_state_one_dimensional_input_and_edge_sizes():
    rng = np.random.default_rng(0)
    for n, m, p in ((1, 1, 1), (3, 2, 4), (7, 1, 2)):
        A = rng.standard_normal((n, n))
        A *= 0.95 / np.max(np.abs(np.linalg.eigvals(A)))
        sys = StateSpace(
            A,
            rng.standard_normal((n, m)),
            rng.standard_normal((p, n)),
            rng.standard_normal((p, m)),
            tuple("abc"[:m]),
            tuple("wxyz"[:p]),
            0.1,
        )
        _check(sys, rng.standard_normal((500, m)), x0=rng.standard_normal(n), tol=1e-12)
    # 1-D input, no states (pure feedthrough), empty record
    A, B, C, D = np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]]), np.array([[0.0]])
    y = simulate_discrete(A, B, C, D, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(y[:, 0], [0.0, 2.0, 1.0])
    y0 = simulate_discrete(
        np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[3.0]], [1.0, 2.0]
    )
    np.testing.assert_allclose(y0[:, 0], [3.0, 6.0])
    assert simulate_discrete(A, B, C, D, np.zeros((0, 1))).shape == (0, 1)


def test_bad_shapes_and_method_are_refused():
    with pytest.raises(ValueError, match="inconsistent"):
        simulate_discrete(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), [[0.0]], np.ones(4))
    with pytest.raises(ValueError, match="method"):
        simulate_discrete(np.eye(1), [[1.0]], [[1.0]], [[0.0]], np.ones(4), method="modal")


def test_sparse_patterns_leave_out_only_zeros():
    """The generated kernel skips zero blocks: whole zero columns, zero inputs and outputs."""
    rng = np.random.default_rng(5)
    n, m, p = 13, 3, 5
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.3)
    A[:, 4] = 0.0
    A *= 0.9 / max(np.max(np.abs(np.linalg.eigvals(A))), 1e-9)
    B = rng.standard_normal((n, m))
    B[:, 1] = 0.0
    C = rng.standard_normal((p, n)) * (rng.random((p, n)) < 0.2)
    D = np.zeros((p, m))
    D[2, 0] = 1.5
    sys = StateSpace(A, B, C, D, ("a", "b", "c"), tuple("vwxyz"), 0.01)
    _check(sys, rng.standard_normal((2000, m)), x0=rng.standard_normal(n), tol=1e-12)


def test_delay_lines_and_dense_rows_take_diagonal_and_column_vectors():
    """A delay line (a shift of the state, covered by diagonals) feeding dense rows (covered
    by columns), the dense states amid the line: the same outputs as dlsim, the dense
    states ordered last, and every nonzero in exactly one vector of the cover."""
    from rpb_opt.analysis.timesim import _cover, _order

    rng = np.random.default_rng(8)
    n, m, p = 45, 2, 7
    A = np.zeros((n, n))
    A[np.arange(1, 30), np.arange(0, 29)] = 1.0  # delay line
    A[np.arange(0, 30), np.arange(0, 30)] = 0.3
    A[30:, :] = rng.standard_normal((15, n)) * 0.05  # dense rows
    A[30:, 30:] += np.diag(np.full(15, 0.5))
    perm = np.r_[0:10, 30:45, 10:30]  # the dense states between parts of the delay line
    A = A[np.ix_(perm, perm)]
    A *= 0.95 / np.max(np.abs(np.linalg.eigvals(A)))
    B = np.zeros((n, m))
    B[perm[0], 0] = 1.0
    B[:, 1] = rng.standard_normal(n) * (rng.random(n) < 0.3)
    C = np.zeros((p, n))
    C[np.arange(p), perm[np.arange(p) * 4]] = 1.0
    D = np.zeros((p, m))
    sys = StateSpace(A, B, C, D, ("a", "b"), tuple("abcdefg"), 0.01)
    _check(sys, rng.standard_normal((3000, m)), x0=rng.standard_normal(n), tol=1e-12)
    o = _order(A)
    assert set(o[-15:]) == set(range(10, 25))  # the dense rows last
    for W in (4, 8):
        mask = A[np.ix_(o, o)] != 0
        items = _cover(mask, W, True)
        assert {kind for _, kind, _, _ in items} == {0, 1}
        hits = np.zeros_like(mask, dtype=int)
        for g, _, _, cols in items:
            for r, c in enumerate(cols):
                if c >= 0:
                    hits[g * W + r, c] += 1
        assert np.array_equal(hits, mask.astype(int))


def test_duplicated_subsystems_are_simulated_once():
    """A plant and its parallel model under the same input (the DSS loop with the plant
    equal to its design model) hold equal states: the compiled path simulates the quotient
    system, with the same outputs as dlsim; one differing coefficient (one ulp), one differing
    initial state or one differing input row keeps every state."""
    from rpb_opt.analysis.timesim import _lumping, _quotient

    rng = np.random.default_rng(3)
    k, m = 20, 2
    P = rng.standard_normal((k, k))
    P *= 0.97 / np.max(np.abs(np.linalg.eigvals(P)))
    Bp = rng.standard_normal((k, m))
    L = rng.standard_normal((3, 2 * k)) * 0.01  # a controller reading both copies
    n = 2 * k + 3
    A = np.zeros((n, n))
    A[:k, :k] = A[k : 2 * k, k : 2 * k] = P
    A[2 * k :, : 2 * k] = L
    A[2 * k :, 2 * k :] = 0.5 * np.eye(3)
    A[:k, 2 * k] = A[k : 2 * k, 2 * k] = 0.1  # the controller acts on both
    B = np.vstack([Bp, Bp, rng.standard_normal((3, m))])
    C = rng.standard_normal((4, n))
    D = np.zeros((4, m))
    x0 = np.r_[np.ones(k), np.ones(k), rng.standard_normal(3)]
    cls = _lumping(A, B, x0)
    assert cls is not None and np.array_equal(cls[:k], cls[k : 2 * k])
    Aq, Bq, Cq, xq = _quotient(A, B, C, x0)
    assert Aq.shape == (k + 3, k + 3)
    sys = StateSpace(A, B, C, D, ("a", "b"), tuple("wxyz"), 0.01)
    _check(sys, rng.standard_normal((3000, m)), x0=x0, tol=1e-12)
    A1 = A.copy()
    A1[k + 3, 5] = np.nextafter(A1[k + 3, 5], np.inf)
    x1 = x0.copy()
    x1[k + 1] = 1.0 + 1e-16 * 4
    B1 = B.copy()
    B1[k, 0] += 1e-9
    for Ax, Bx, xx in ((A1, B, x0), (A, B, x1), (A, B1, x0)):
        assert _quotient(Ax, Bx, C, xx)[0].shape == (n, n)
    assert _lumping(P, Bp, np.zeros(k)) is None


def _rpb_lumped_loop(root):
    """The nominal RPB loop at 50 km/h with its roller excitation in series, and its
    lumped state matrix."""
    from rpb_opt.analysis.timesim import _quotient

    cfg = load_rpb_config(root / "configs/rpb/rpb_50kmh.yaml")
    setup = rpb_setup(cfg)
    V = cfg.speed_kmh / 3.6
    L = rpb_loops(setup, V)
    exc = roller_excitation(cfg, V, setup.design.value("frame.half_wheelbase"))
    aug = series_input(exc, L.sampled, list(TRACK_INPUTS))
    return aug, _quotient(aug.A, aug.B, aug.C, np.zeros(aug.n))[0]


def test_the_rpb_loop_is_lumped(root):
    """The nominal RPB loop (plant = design model): the plant's and the model's states and the
    shared wheelbase delay of the roller excitation are simulated once (96 -> 72 states)."""
    aug, Aq = _rpb_lumped_loop(root)
    assert (aug.n, Aq.shape[0]) == (96, 72)


def _random_system(rng, n, m, p, dt=0.01) -> StateSpace:
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.4)
    A *= 0.97 / np.max(np.abs(np.linalg.eigvals(A)))
    return StateSpace(
        A,
        rng.standard_normal((n, m)),
        rng.standard_normal((p, n)) * (rng.random((p, n)) < 0.3),
        rng.standard_normal((p, m)),
        tuple(f"u{i}" for i in range(m)),
        tuple(f"y{i}" for i in range(p)),
        dt,
    )


def test_threaded_path_on_strided_fortran_and_one_dimensional_inputs():
    """The page-faulting thread with inputs that are not C-ordered (a Fortran-ordered array,
    every second row of a larger one), an initial state, a 1-D input, records shorter than
    the 8 samples the outputs are streamed by and not a multiple of them, and a system
    without outputs: dlsim's outputs, the same as the single-threaded kernel's."""
    rng = np.random.default_rng(21)
    sys = _random_system(rng, 40, 3, 6)
    x0 = rng.standard_normal(40)
    uf = np.asfortranarray(rng.standard_normal((20_003, 3)))
    _check(sys, uf, x0=x0, tol=1e-12)
    wide = rng.standard_normal((2 * 9_001, 5))
    _check(sys, wide[::2, 1:4], x0=x0, tol=1e-12)
    for N in (1, 7, 8, 9, 1_001):
        _check(sys, rng.standard_normal((N, 3)), x0=x0, tol=1e-12)
    one = _random_system(rng, 36, 1, 4)
    u1 = rng.standard_normal(30_000)
    ref = scipy.signal.dlsim((one.A, one.B, one.C, one.D, one.dt), u1)[1]
    for threads in (1, 2):
        y = simulate_discrete(one.A, one.B, one.C, one.D, u1, threads=threads)
        assert _rel_error(y, ref) < 1e-12
    none = simulate_discrete(sys.A, sys.B, np.zeros((0, 40)), np.zeros((0, 3)), uf, threads=2)
    assert none.shape == (20_003, 0)


def test_the_thread_is_taken_for_large_systems_and_outputs_with_two_cpus():
    """``threads=None``: the page-faulting thread for the RPB-sized loop when the process may
    run on two CPUs, not on one CPU (the process's real affinity, restored afterwards), not
    for small systems or short records; a bad value is refused."""
    from rpb_opt.analysis.timesim import _POPULATE_BYTES, _SMALL, _auto_threads

    cpus = os.sched_getaffinity(0)
    assert _auto_threads(_SMALL, 10 * _POPULATE_BYTES) == 1
    assert _auto_threads(72, _POPULATE_BYTES - 8) == 1
    assert _auto_threads(72, _POPULATE_BYTES) == (2 if len(cpus) >= 2 else 1)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        assert _auto_threads(72, _POPULATE_BYTES) == 1
    finally:
        os.sched_setaffinity(0, cpus)
    with pytest.raises(ValueError, match="threads"):
        simulate_discrete(np.eye(1), [[1.0]], [[1.0]], [[0.0]], np.ones(4), threads=3)


def test_threaded_outputs_are_aligned_for_streaming_stores():
    """The outputs the thread's kernel streams out start on a 64-byte boundary and hold
    exactly what is returned (no value of the padding leaks in)."""
    from rpb_opt.analysis.timesim import _aligned_empty

    for N, p in ((1, 1), (9, 5), (300, 36)):
        Y = _aligned_empty(N, p)
        assert Y.shape == (N, p) and Y.ctypes.data % 64 == 0 and Y.flags.c_contiguous


@pytest.mark.parametrize(
    ("define", "started", "refused"),
    [
        # madvise refuses the advice (EINVAL, as on Linux before 5.14): the thread stops at
        # its first chunk and the recursion's streaming stores fault every page themselves
        ("-DRPB_POPULATE_ADVICE=-1", True, True),
        # the thread cannot be created (EAGAIN, as at a process limit): the recursion runs
        # alone
        ("-DRPB_THREAD_CREATE(th,attr,fn,arg)=11", False, False),
    ],
)
def test_the_threaded_kernel_falls_back_when_the_thread_or_the_advice_is_refused(
    define, started, refused
):
    """The two refusals the page-faulting thread can meet, built into the kernel: the same
    outputs to the bit as the single-threaded kernel, and dlsim's to rounding."""
    from rpb_opt.analysis.timesim import _outputs_pattern

    rng = np.random.default_rng(5)
    sys = _random_system(rng, 40, 3, 6)
    u = rng.standard_normal((160_003, 3))  # 7.7 MB of outputs: more than one 2 MB chunk
    x0 = rng.standard_normal(40)
    ref = scipy.signal.dlsim((sys.A, sys.B, sys.C, sys.D, sys.dt), u, x0=x0)[1]
    alone = _outputs_pattern(sys.A, sys.B, sys.C, sys.D, u, x0, threads=1)
    info: dict = {}
    y = _outputs_pattern(sys.A, sys.B, sys.C, sys.D, u, x0, threads=2, defines=(define,), info=info)
    assert info == {"thread_started": started, "advice_refused": refused}
    assert np.array_equal(y, alone)
    assert _rel_error(y, ref) < 1e-12
    normal: dict = {}
    _outputs_pattern(sys.A, sys.B, sys.C, sys.D, u[:20_000], x0, threads=2, info=normal)
    assert normal["thread_started"] is True  # (the advice itself needs Linux >= 5.14)


def test_proportional_columns_of_the_dense_rows_are_factored():
    """A filter driving dense rows through one input direction (columns u v_j, rank 1, as
    the roller excitation drives the RPB plant): the group is found, U V equals the block to
    rounding, the simulation equals dlsim's with and without the factoring; a column moved
    off the direction by 1e-9 stays out of the group, as do the sparse rows' entries."""
    from rpb_opt.analysis.timesim import _factor_columns

    rng = np.random.default_rng(17)
    nf, nd, m, p = 12, 20, 2, 5
    n = nf + nd + 8
    A = np.zeros((n, n))
    A[:nf, :nf] = np.diag(np.full(nf, 0.6)) + np.diag(np.full(nf - 1, 0.2), -1)  # the filter
    u_dir = rng.standard_normal(nd)
    v = rng.standard_normal(nf)
    A[nf : nf + nd, :nf] = np.outer(u_dir, v) * 0.05  # rank 1: the filter's output, one input
    A[nf : nf + nd, nf:] = rng.standard_normal((nd, nd + 8)) * 0.04  # dense rows
    A[nf + nd :, nf + nd :] = np.diag(np.full(8, 0.3))
    A[nf + nd :, nf] = 0.1
    A *= 0.96 / np.max(np.abs(np.linalg.eigvals(A)))
    B = np.zeros((n, m))
    B[0, 0] = 1.0
    B[nf:, 1] = rng.standard_normal(nd + 8) * 0.1
    C = rng.standard_normal((p, n)) * (rng.random((p, n)) < 0.3)
    D = np.zeros((p, m))
    Ar, U, V = _factor_columns(A, 8)
    dense = np.flatnonzero(np.count_nonzero(A, axis=1) > n // 4)
    assert U.shape == (n, 1) and set(np.flatnonzero(V[0])) == set(range(nf))
    assert set(np.flatnonzero(U[:, 0])) <= set(dense)
    np.testing.assert_allclose(Ar + U @ V, A, rtol=0, atol=1e-15 * np.abs(A).max())
    sys = StateSpace(A, B, C, D, ("a", "b"), tuple("vwxyz"), 0.01)
    _check(sys, rng.standard_normal((5000, m)), x0=rng.standard_normal(n), tol=1e-12)
    A2 = A.copy()
    A2[nf + 3, 4] *= 1 + 1e-9
    Ar2, U2, V2 = _factor_columns(A2, 8)
    assert 4 not in np.flatnonzero(V2[0]) and len(np.flatnonzero(V2[0])) == nf - 1
    assert _factor_columns(A[:, :], 32) is None  # the columns span no more than one vector


def test_the_rpb_loops_excitation_columns_are_factored(root):
    """The lumped RPB loop: the roller excitation's couplings into the plant's dense rows
    are four groups of proportional columns (one per excitation component, 34 columns)."""
    from rpb_opt.analysis.timesim import _factor_columns

    aug, Aq = _rpb_lumped_loop(root)
    Ar, U, Vf = _factor_columns(Aq, 8)
    assert U.shape[1] == 4 and np.count_nonzero(Vf) == 34
    assert np.abs(Ar + U @ Vf - Aq).max() <= 1e-15 * np.abs(Aq).max()
