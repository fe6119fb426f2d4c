"""Batched linear-algebra helpers (arrays with leading batch dimensions)."""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg


def zeros(batch: tuple[int, ...], r: int, c: int) -> np.ndarray:
    return np.zeros((*batch, r, c))


def eye(batch: tuple[int, ...], n: int) -> np.ndarray:
    return np.broadcast_to(np.eye(n), (*batch, n, n)).copy()


def block(rows: list[list[np.ndarray]]) -> np.ndarray:
    """np.block for batched matrices (all blocks share the leading batch shape)."""
    return np.concatenate([np.concatenate(r, axis=-1) for r in rows], axis=-2)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (batched): expm([[A, B], [0, 0]] dt)."""
    n, m = A.shape[-1], B.shape[-1]
    batch = A.shape[:-2]
    Mx = block([[A, B], [zeros(batch, m, n), zeros(batch, m, m)]]) * dt
    E = scipy.linalg.expm(Mx)
    return E[..., :n, :n], E[..., :n, n:]


def dlyap_doubling(A: np.ndarray, Q: np.ndarray, max_iter: int = 64) -> np.ndarray:
    """Solve X = A X A^T + Q by the doubling (squared Smith) iteration, batched.

    After k steps X holds sum_{j < 2^k} A^j Q A^jT; the remainder is bounded by
    ||A^(2^k)||^2 ||X||, so the loop stops once ||A^(2^k)|| < 1e-10 (every entry of X, not
    only the largest, has then converged)."""
    X = Q.copy()
    Ak = A.copy()
    for _ in range(max_iter):
        X = X + Ak @ X @ np.swapaxes(Ak, -1, -2)
        Ak = Ak @ Ak
        if np.max(np.abs(Ak)) < 1e-10:
            break
    return X


def balanced_companion(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of a proper ``num/den`` (highest power first, ``den`` monic): the
    controllable canonical form, then the diagonal similarity of
    ``scipy.linalg.matrix_balance`` (powers of 2, exact) so that the entries of A stay of one
    order of magnitude."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    d = num[0]
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (num[1:] - d * den[1:])[None, :]
    Ab, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return Ab, B / scale[:, None], C * scale[None, :], np.array([[d]])


def spectral_abscissa(A: np.ndarray) -> np.ndarray:
    return np.max(np.linalg.eigvals(A).real, axis=-1)


def spectral_radius(A: np.ndarray) -> np.ndarray:
    return np.max(np.abs(np.linalg.eigvals(A)), axis=-1)


# ---------------------------------------------------------------------------------------
# The same batched computations with the batch spread over the cores
# ---------------------------------------------------------------------------------------
# numpy's stacked matmul and LAPACK drivers work matrix by matrix and release the
# interpreter lock, so the parts of a batch can run on threads; every matrix sees exactly
# the operations of the whole-batch call, so the results are the same bit for bit.

_POOL: list = []  # the worker threads' executor, created at the first use
_POOL_LOCK = threading.Lock()

#: Below this many matrices a batch is not split (the hand-over costs more than it saves).
MIN_SPLIT_BATCH = 32


def batch_workers() -> int:
    """Threads a batch is spread over: the cores, at most 4 (this process's affinity)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(n, 4))


def _forget_pool_in_child() -> None:
    """A forked child has none of the parent's threads: it starts its own executor."""
    global _POOL_LOCK
    _POOL.clear()
    _POOL_LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def _executor():
    with _POOL_LOCK:
        if not _POOL:
            _POOL.append(
                ThreadPoolExecutor(max(1, batch_workers() - 1), thread_name_prefix="rpb-batch")
            )
        return _POOL[0]


def _parts(N: int, min_batch: int) -> list[slice]:
    if threading.current_thread().name.startswith("rpb-batch"):  # inside a part: no nesting
        return [slice(0, N)]
    k = min(batch_workers(), N // max(min_batch, 1))
    if k <= 1:
        return [slice(0, N)]
    edges = [round(i * N / k) for i in range(k + 1)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _with_errstate(fn):
    """``fn`` under the caller's numpy error handling (np.errstate is per thread)."""
    err = np.geterr()

    def run(*args):
        with np.errstate(**err):
            return fn(*args)

    return run


def map_batch(fn, *arrays: np.ndarray, min_batch: int = MIN_SPLIT_BATCH):
    """``fn(*arrays)`` for a function that works matrix by matrix along the first axis
    (e.g. ``np.linalg.eigvals``), the batch in parts on threads; the parts' results
    (arrays, or tuples of arrays) concatenated along the first axis."""
    sl = _parts(arrays[0].shape[0], min_batch)
    if len(sl) == 1:
        return fn(*arrays)
    ex = _executor()
    futs = [ex.submit(_with_errstate(fn), *(a[s] for a in arrays)) for s in sl[1:]]
    first = fn(*(a[sl[0]] for a in arrays))
    rest = [f.result() for f in futs]
    if isinstance(first, tuple):
        return tuple(np.concatenate(p) for p in zip(first, *rest, strict=True))
    return np.concatenate([first, *rest])


def eigvals_batch(A: np.ndarray, min_batch: int = MIN_SPLIT_BATCH) -> np.ndarray:
    """``np.linalg.eigvals(A)`` of a batch (N, n, n), in parts on threads (the same values:
    LAPACK's geev per matrix)."""
    if A.ndim < 3:
        return np.linalg.eigvals(A)
    return map_batch(np.linalg.eigvals, A, min_batch=min_batch)


def _doubling_steps(A: np.ndarray, Q: np.ndarray, max_iter: int):
    """The loop of :func:`dlyap_doubling` on one part; also returns A^(2^k) and k."""
    X = Q.copy()
    Ak = A.copy()
    k = 0
    while k < max_iter:
        X = X + Ak @ X @ np.swapaxes(Ak, -1, -2)
        Ak = Ak @ Ak
        k += 1
        if np.max(np.abs(Ak)) < 1e-10:
            break
    return X, Ak, k


def dlyap_doubling_batch(
    A: np.ndarray, Q: np.ndarray, max_iter: int = 64, min_batch: int = MIN_SPLIT_BATCH
) -> np.ndarray:
    """:func:`dlyap_doubling` of a batch (N, n, n) with the batch in parts on threads: the
    same X bit for bit. The whole-batch loop stops at the first step k at which every
    part's ``max |A^(2^k)|`` is below 1e-10, i.e. at the largest of the parts' own stopping
    steps: once a part is below 1e-10 it stays below (``|(A^2)_ij| <= n max|A_ij|^2``), so
    the parts that stopped earlier take the remaining steps afterwards."""
    sl = _parts(A.shape[0], min_batch) if A.ndim == 3 and Q.shape == A.shape else []
    if len(sl) < 2:
        return dlyap_doubling(A, Q, max_iter)
    ex = _executor()
    futs = [ex.submit(_with_errstate(_doubling_steps), A[s], Q[s], max_iter) for s in sl[1:]]
    runs = [_doubling_steps(A[sl[0]], Q[sl[0]], max_iter)] + [f.result() for f in futs]
    K = max(k for _, _, k in runs)
    out = []
    for X, Ak, k in runs:
        for _ in range(K - k):
            X = X + Ak @ X @ np.swapaxes(Ak, -1, -2)
            Ak = Ak @ Ak
        out.append(X)
    return np.concatenate(out)
