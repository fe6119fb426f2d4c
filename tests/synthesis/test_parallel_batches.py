"""The batched computations of the robust synthesis spread over threads give the same
numbers bit for bit as the whole-batch calls they replace: the doubling (whose stopping
step is the batch's), the eigenvalues, the output RMS of the analyses, the memo of the
Gramians, and the command ``robust synth`` with its analyses beside the synthesis against
the same command run in sequence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import cli
from rpb_opt import linalg as LA
from rpb_opt.analysis.variance import output_rms
from rpb_opt.config.robust import load_robust_config
from rpb_opt.models.statespace import StateSpace
from rpb_opt.synthesis import h2 as H
from rpb_opt.synthesis import robust as R

ROOT = Path(__file__).resolve().parents[2]
RIG1 = ROOT / "configs" / "rig" / "actlab_case1.yaml"


def _batch(N: int, n: int, seed: int, unstable: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Stable matrices with spectral radii spread over [0.2, 0.9995] (so the parts of the
    batch stop at different doubling steps), ``unstable`` of them with radius 1.2, and
    Q = B B^T."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n))
    r = rng.uniform(0.2, 0.9995, N)
    r[rng.permutation(N)[:unstable]] = 1.2
    A *= (r / np.abs(np.linalg.eigvals(A)).max(-1))[:, None, None]
    B = rng.standard_normal((N, n, 2))
    return A, B @ np.swapaxes(B, -1, -2)


def _steps(A: np.ndarray, Q: np.ndarray) -> int:
    return LA._doubling_steps(A, Q, 64)[2]


@pytest.mark.parametrize("workers", [2, 3, 4])
def test_doubling_in_parts_equals_the_whole_batch_bit_for_bit(monkeypatch, workers):
    monkeypatch.setattr(LA, "batch_workers", lambda: workers)
    for N, n, unstable in ((256, 20, 0), (257, 9, 0), (301, 6, 3), (64, 4, 0)):
        A, Q = _batch(N, n, N + n, unstable)
        parts = LA._parts(N, LA.MIN_SPLIT_BATCH)
        assert len(parts) == min(workers, N // LA.MIN_SPLIT_BATCH) > 1
        # the parts stop at different steps on their own: the test sees the hand-over
        with np.errstate(over="ignore", invalid="ignore"):
            own = {_steps(A[s], Q[s]) for s in parts}
            assert len(own) > 1 or unstable
            want = LA.dlyap_doubling(A, Q)
            got = LA.dlyap_doubling_batch(A, Q)
        assert got.tobytes() == want.tobytes()
    # a small batch, an unbatched matrix and a shared Q go the whole-batch way
    A, Q = _batch(40, 5, 1)
    assert LA.dlyap_doubling_batch(A, Q).tobytes() == LA.dlyap_doubling(A, Q).tobytes()
    X = LA.dlyap_doubling_batch(A[0], Q[0])
    assert X.tobytes() == LA.dlyap_doubling(A[0], Q[0]).tobytes()


def test_doubling_in_parts_solves_the_lyapunov_equation():
    """Independent check of the numbers: scipy's Bartels-Stewart solution."""
    import scipy.linalg

    A, Q = _batch(96, 7, 11)
    X = LA.dlyap_doubling_batch(A, Q)
    for v in (0, 47, 95):
        ref = scipy.linalg.solve_discrete_lyapunov(A[v], Q[v])
        np.testing.assert_allclose(X[v], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def test_eigenvalues_in_parts_equal_the_whole_batch(monkeypatch):
    monkeypatch.setattr(LA, "batch_workers", lambda: 2)
    A, _ = _batch(200, 12, 3)
    for M in (A, np.triu(A)):  # complex eigenvalues, and real ones only (real dtype)
        want, got = np.linalg.eigvals(M), LA.eigvals_batch(M)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
    S = np.triu(A)
    S[:100] = A[:100]  # one part real, the other complex: concatenated as the whole batch
    want, got = np.linalg.eigvals(S), LA.eigvals_batch(S)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    w, v = LA.map_batch(np.linalg.eigh, A + np.swapaxes(A, -1, -2))
    w0, v0 = np.linalg.eigh(A + np.swapaxes(A, -1, -2))
    assert w.tobytes() == w0.tobytes() and v.tobytes() == v0.tobytes()


def test_analysis_rms_equals_the_variance_module(monkeypatch):
    monkeypatch.setattr(LA, "batch_workers", lambda: 2)
    rng = np.random.default_rng(4)
    A, _ = _batch(150, 10, 8)
    B, C, D = (
        rng.standard_normal((150, 10, 3)),
        rng.standard_normal((150, 4, 10)),
        rng.standard_normal((150, 4, 3)),
    )
    sys = StateSpace(A, B, C, D, ("a", "b", "c"), ("p", "q", "r", "s"), 1e-3)
    var = np.array([0.0, 2.0, 0.5])
    assert R._output_rms(sys, var).tobytes() == output_rms(sys, var).tobytes()


def test_gramian_memo_returns_the_solution_of_the_same_equation_only():
    A, _ = _batch(64, 6, 21)
    B = np.random.default_rng(2).standard_normal((64, 6, 2))
    first = H._gramians(A, B)
    want = LA.dlyap_doubling(A, B @ np.swapaxes(B, -1, -2))
    assert first.tobytes() == want.tobytes() and not first.flags.writeable
    assert H._gramians(A.copy(), B.copy()) is first  # same content: the same solution
    A2 = A.copy()
    A2[5, 2, 3] = np.nextafter(A2[5, 2, 3], np.inf)  # one ulp: a new equation
    other = H._gramians(A2, B)
    assert other is not first
    assert other.tobytes() == LA.dlyap_doubling(A2, B @ np.swapaxes(B, -1, -2)).tobytes()
    reg = H._gramians(A, B, 1e-10)  # the regularised equation is another one too
    assert reg.tobytes() != first.tobytes()


def _small_h2(tmp_path: Path) -> Path:
    p = tmp_path / "small_h2.yaml"
    p.write_text(
        f"name: small_h2\nrig_config: {RIG1}\n"
        "uncertainty:\n  a_a: {rel: 0.05}\n  g_a: {rel: 0.05}\n  c_e1: {rel: 0.05}\n"
        "monte_carlo: {samples: 60, seed: 3, time_simulations: 2}\n"
        "synthesis: {check_samples: 30, max_iterations: 4}\n"
    )
    return p


def _numbers(out):
    """The JSON without the timing fields (NaN as a string, so that it compares equal)."""
    if isinstance(out, dict):
        return {k: _numbers(v) for k, v in out.items() if "time" not in k and k != "wall_s"}
    if isinstance(out, list):
        return [_numbers(v) for v in out]
    if isinstance(out, float) and np.isnan(out):
        return "nan"
    return out


def test_synth_with_threads_prints_what_the_sequential_run_prints(tmp_path, capsys, monkeypatch):
    cfg = _small_h2(tmp_path)
    assert load_robust_config(cfg).synthesis.method == "h2"
    argv = ["robust", "synth", str(cfg), "--json"]
    assert cli.main(argv) == 0
    threaded = json.loads(capsys.readouterr().out)
    assert threaded["success"] and threaded["synthesised"]["monte_carlo"]["n_time_simulations"]
    monkeypatch.setattr(LA, "batch_workers", lambda: 1)  # one core: no thread, every batch whole
    assert cli.main(argv) == 0
    sequential = json.loads(capsys.readouterr().out)
    assert list(threaded) == list(sequential)  # key order included
    assert _numbers(threaded) == _numbers(sequential)


def _child_batches(q) -> None:
    A, Q = _batch(100, 6, 9)
    q.put(LA.dlyap_doubling_batch(A, Q).tobytes() == LA.dlyap_doubling(A, Q).tobytes())


def test_a_forked_child_runs_its_own_threads(monkeypatch):
    """After a fork (the local worker pool forks its workers) the parent's threads are gone:
    the child starts its own executor instead of waiting on the parent's."""
    import multiprocessing

    monkeypatch.setattr(LA, "batch_workers", lambda: 2)
    A, Q = _batch(100, 6, 9)
    LA.dlyap_doubling_batch(A, Q)  # the parent's executor exists
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_batches, args=(q,))
    p.start()
    p.join(120)
    assert p.exitcode == 0 and q.get(timeout=5)
