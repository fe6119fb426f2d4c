"""Time simulation of discrete state-space systems, x[k+1] = A x[k] + B u[k],
y[k] = C x[k] + D u[k], from x[0] = x0: the recursion of ``scipy.signal.dlsim`` without its
Python loop over the samples.

Two methods (``docs/performance.md`` has the measurements):

- ``"c"``: the recursion as C code generated for the system's sizes and its pattern of
  nonzero 4-row blocks of A^T, B^T, C^T, D^T (states and outputs held in AVX vectors, zero
  blocks left out), compiled with the system C compiler once per pattern and machine,
  kept under ``$RPB_OPT_CACHE`` or ``~/.cache/rpb_opt`` and loaded by ctypes. It adds the
  columns of A, B, C, D as dlsim's matrix-vector products do and leaves out only exact
  zeros, so it agrees with dlsim to rounding.
- ``"blocks"``: no compiler needed. The record is cut into ``K`` blocks of ``L ~ sqrt(N)``
  samples; one recursion over the ``L`` offsets, batched over the blocks (matrix products
  of ``(K, n)`` by ``(n, n)``), gives every block's forced response from a zero start; a
  recursion over the ``K`` block starts with ``A^L`` chains them; the free response
  ``C A^i x[jL]`` is one more matrix product. It only regroups the sums (no modal form,
  which would lose accuracy on these ill-conditioned loops).

``"auto"`` uses ``"c"`` where a compiler is found (up to 160 states), else ``"blocks"``.

Before the kernel is generated, states that stay equal are simulated once (exact lumping)
and groups of proportional columns of the dense rows are added through one signal each
(factoring, to rounding). With ``threads=2`` (the default for large systems and outputs on
two or more CPUs) a second thread faults the output's pages in while the recursion runs,
and the outputs are streamed out with non-temporal stores: the same outputs to the bit.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

__all__ = ["simulate_discrete", "compiled_kernel_available", "build_library"]

_CFLAGS = ["-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=fast"]
# tuned for the build machine (the cache key holds its CPU); plain -O3 where refused
_CFLAGS_NATIVE = ["-march=native"]
_CFLAGS_KERNEL = ["-O3", "-fPIC", "-shared", "-std=gnu99", "-ffp-contract=fast", "-pthread"]
_SMALL = 32  # up to this many states: 4-row columns only (as fast as any cover measured)
_POPULATE_BYTES = 8 << 20  # outputs from this size on: their pages faulted in a second thread
_MAX_STATES = 160  # generated code and stack arrays grow as n^2; beyond, the block recursion


def _cache_dir() -> Path:
    root = os.environ.get("RPB_OPT_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "rpb_opt"
    )
    return Path(root)


def _compiler() -> str | None:
    for cand in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cand and shutil.which(cand):
            return cand
    return None


def _cpu_signature() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            lines = [ln for ln in fh if ln.startswith(("model name", "flags"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor()


def build_library(name: str, source: str, defines: list[str], flags: list[str] | None = None):
    """Compile ``source`` into a shared library (ctypes.CDLL) once per source, defines,
    flags, compiler and machine, kept in the cache directory; None without a working C
    compiler. ``-march=native`` is tried first (the key holds the CPU), then without."""
    cc = _compiler()
    if cc is None:
        return None
    flags = _CFLAGS if flags is None else flags
    key = hashlib.sha256(
        "\0".join(
            [source, *flags, *_CFLAGS_NATIVE, *defines, cc, platform.machine(), _cpu_signature()]
        ).encode()
    ).hexdigest()[:16]
    lib = _cache_dir() / f"{name}-{key}.so"
    if not lib.is_file():
        try:
            lib.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
                src, out = Path(tmp) / f"{name}.c", Path(tmp) / f"{name}.so"
                src.write_text(source)
                for extra in (_CFLAGS_NATIVE, []):
                    cmd = [cc, *flags, *extra, *defines, "-o", str(out), str(src)]
                    if subprocess.run(cmd, capture_output=True).returncode == 0:
                        break
                else:
                    return None
                os.replace(out, lib)  # atomic: concurrent processes see a whole library
        except OSError:
            return None
    return ctypes.CDLL(str(lib))


_KERNEL_HEAD = r"""
/* y[t] = C x[t] + D u[t], x[t+1] = A x[t] + B u[t], generated for one pattern of the
   matrices: every product is a sum of vectors of W rows, each a column times a broadcast
   element (x[j], u[j]) or a diagonal times W consecutive states. */
#include <string.h>
typedef double vw __attribute__((vector_size(8 * W)));
typedef double vwu __attribute__((vector_size(8 * W), aligned(8)));
#define LD(p) (*(const vwu *)(p))
"""

_THREADED_HEAD = r"""
/* rpb_simulate_populated: the same recursion while a second thread faults the pages of Y
   in (MADV_POPULATE_WRITE: writable, zeroed by the kernel, contents of pages already
   written left as they are, so no race with the recursion's stores), 2 MB at a time ahead
   of it; the outputs are written with non-temporal stores (Y 64-byte aligned). Returns 1
   when the thread ran, 2 when it ran but the advice was refused (the recursion faults the
   rest), 0 when it could not be started (the recursion faults its own pages), -1 when it
   could not be joined. */
#include <pthread.h>
#include <stdint.h>
#include <sys/mman.h>
#ifndef MADV_POPULATE_WRITE
#define MADV_POPULATE_WRITE 23 /* Linux >= 5.14; refused (EINVAL) before */
#endif
/* the advice and the thread start, as macros so that the tests can build the refusals */
#ifndef RPB_POPULATE_ADVICE
#define RPB_POPULATE_ADVICE MADV_POPULATE_WRITE
#endif
#ifndef RPB_THREAD_CREATE
#define RPB_THREAD_CREATE(th, attr, fn, arg) pthread_create(th, attr, fn, arg)
#endif
#define PAGE 4096
#define CHUNK (2u << 20)
#if defined(__AVX512F__)
#include <immintrin.h>
#define SV 8
#define STREAM(d, s) _mm512_stream_pd((d), _mm512_load_pd(s))
#define FENCE() _mm_sfence()
#elif defined(__AVX__)
#include <immintrin.h>
#define SV 4
#define STREAM(d, s) _mm256_stream_pd((d), _mm256_load_pd(s))
#define FENCE() _mm_sfence()
#elif defined(__SSE2__)
#include <emmintrin.h>
#define SV 2
#define STREAM(d, s) _mm_stream_pd((d), _mm_load_pd(s))
#define FENCE() _mm_sfence()
#else
#define SV 1
#define STREAM(d, s) (*(d) = *(s))
#define FENCE() ((void)0)
#endif
struct span { uintptr_t lo, hi; int refused; };
static void *populate(void *arg)
{
    struct span *s = arg;
    for (uintptr_t a = s->lo; a < s->hi; a += CHUNK) {
        uintptr_t e = s->hi - a > CHUNK ? a + CHUNK : s->hi;
        if (madvise((void *)a, e - a, RPB_POPULATE_ADVICE) != 0) {
            s->refused = 1; /* the recursion's stores fault the rest */
            break;
        }
    }
    return 0;
}
"""


@cache
def _avx512() -> bool:
    return "avx512f" in _cpu_signature()


def _order(A: np.ndarray) -> np.ndarray:
    """States with many couplings (the rows of the dense, sampled plant and controller)
    after the others, each in its order: the dense rows fill whole vectors, and the runs of
    consecutive states (delay lines, diagonals) stay consecutive."""
    dense = np.count_nonzero(A, axis=1) > A.shape[0] // 4
    return np.concatenate([np.flatnonzero(~dense), np.flatnonzero(dense)])


def _cover(mask: np.ndarray, W: int, diagonals: bool) -> list[tuple[int, int, int, np.ndarray]]:
    """Cover the nonzeros of ``mask`` (rows, cols) by vectors of W rows (row groups), each
    a column ``j`` of the group (kind 0, times the broadcast element j) or a diagonal
    starting at column ``c`` (kind 1, entries (r, c + r), times elements c..c+W-1); greedy,
    the vector covering most uncovered nonzeros first, every nonzero exactly once.
    Returns (group, kind, j or c, columns per row with -1 for none)."""
    R, ncol = mask.shape
    M = np.zeros((-(-R // W) * W, ncol), bool)
    M[:R] = mask
    items = []
    for g in range(M.shape[0] // W):
        U = M[g * W : (g + 1) * W].copy()
        while U.any():
            counts = U.sum(axis=0)
            kind, j = 0, int(np.argmax(counts))
            best = counts[j]
            if diagonals:
                Up = np.zeros((W, ncol + 2 * (W - 1)), bool)
                Up[:, W - 1 : W - 1 + ncol] = U
                dc = np.sum([Up[r, r : r + ncol + W - 1] for r in range(W)], axis=0)
                d = int(np.argmax(dc))
                if dc[d] > best:
                    kind, j = 1, d - (W - 1)
            cols = np.full(W, -1)
            for r in range(W):
                c = j + r * kind
                if 0 <= c < ncol and U[r, c]:
                    cols[r], U[r, c] = c, False
            items.append((g, kind, j, cols))
    return sorted(items, key=lambda it: (it[1], it[2]))  # same operand together: one load


def _emit_sum(
    items, name: str, vec: str, acc: dict[int, str] | None = None
) -> tuple[list[str], dict[int, str]]:
    """C statements accumulating ``name`` (the vectors) times ``vec`` per row group, into
    the accumulators ``acc`` (row group -> C name) where given."""
    lines, acc = [], {} if acc is None else acc
    for k, (g, kind, j, _) in enumerate(items):
        term = f"{name}[{k}] * {vec}[{j}]" if kind == 0 else f"{name}[{k}] * LD({vec} + ({j}))"
        if g in acc:
            lines.append(f"        {acc[g]} += {term};")
        else:
            acc[g] = f"{name.lower()}{g}"
            lines.append(f"        vw {acc[g]} = {term};")
    return lines, acc


def _step_lines(plans, n: int, m: int, p: int, W: int, store: list[str]) -> list[str]:
    """The loop over the samples: y[t] (the vectors ``yn``, written by ``store``), then
    x[t+1] into ``x``; with factored columns (:func:`_factor_columns`) their signals
    s = V x first, and U s added to A x after its other columns."""
    iA, iB, iC, iD, iU, iV = plans
    gx, gy = -(-n // W), -(-p // W)
    body = [
        "    for (long t = 0; t < N; ++t) {",
        f"        const double *restrict ut = u + t * {m};",
        f"        vw xn[{gx}], yn[{gy}];",
    ]
    if iV:
        body.append(f"        double s[{max(i for i, _ in iV) + 1}];")
        seen = set()
        for q, (i, j) in enumerate(iV):
            body.append(f"        s[{i}] {'+=' if i in seen else '='} V[{q}] * x[{j}];")
            seen.add(i)
    for prod, feed, dst, groups in ((iC, iD, "yn", gy), (iA, iB, "xn", gx)):
        l1, a1 = _emit_sum(prod, "C" if dst == "yn" else "A", "x")
        if dst == "xn" and iU:
            l1 += _emit_sum(iU, "U", "s", a1)[0]
        l2, a2 = _emit_sum(feed, "D" if dst == "yn" else "B", "ut")
        body += l1 + l2
        for g in range(groups):
            terms = [a[g] for a in (a1, a2) if g in a]  # (C x) + (D u), (A x) + (B u): dlsim's sums
            body.append(f"        {dst}[{g}] = {' + '.join(terms) if terms else '(vw){0}'};")
        if dst == "yn":
            body += store
    return [*body, *_store_lines("x", "xn", n, W), "    }"]


def _store_lines(dst: str, src: str, count: int, W: int) -> list[str]:
    """``count`` doubles of the vectors ``src`` to ``dst``: whole vectors as vector stores
    (a memcpy of this size is a call to the C library each step, whose narrower stores the
    next step's vector loads of the state cannot be forwarded from), the rest by memcpy."""
    lines = [f"        *(vwu *)({dst} + {g * W}) = {src}[{g}];" for g in range(count // W)]
    if count % W:
        g = count // W
        lines.append(f"        memcpy({dst} + {g * W}, &{src}[{g}], sizeof(double) * {count % W});")
    return lines


def _kernel_source(plans, n: int, m: int, p: int, W: int) -> str:
    gx = -(-n // W)
    ka, kb, kc, kd, ku, kv = (max(len(x), 1) for x in plans)
    head = [
        "    const double *Up, const double *Vp, const double *restrict u, const double *x0,",
        "    double *restrict Y)",
        "{",
        f"    vw A[{ka}], B[{kb}], C[{kc}], D[{kd}], U[{ku}];",
        f"    double V[{kv}];",
        "    memcpy(A, Ap, sizeof A); memcpy(B, Bp, sizeof B);",
        "    memcpy(C, Cp, sizeof C); memcpy(D, Dp, sizeof D);",
        "    memcpy(U, Up, sizeof U); memcpy(V, Vp, sizeof V);",
        f"    double xb[{(gx + 2) * W}];  /* the state between W zeros: diagonals read past it */",
        f"    double *x = xb + {W};",
        "    memset(xb, 0, sizeof xb);",
        f"    memcpy(x, x0, sizeof(double) * {n});",
    ]
    args = "(long N, const double *Ap, const double *Bp, const double *Cp, const double *Dp,"
    plain = _store_lines(f"Y + t * {p}", "yn", p, W)
    # the outputs of 8 samples (8p doubles: whole cache lines of a 64-byte aligned Y) are
    # gathered in L1 and streamed out past the caches, one aligned vector at a time
    stream = [
        *_store_lines(f"stage + (t & 7) * {p}", "yn", p, W),
        "        if ((t & 7) == 7)",
        f"            for (int i = 0; i < {8 * p}; i += SV)",
        f"                STREAM(Y + (t - 7) * {p} + i, stage + i);",
    ]
    body = [
        f"#define W {W}",
        _KERNEL_HEAD,
        "void rpb_simulate" + args,
        *head,
        *_step_lines(plans, n, m, p, W, plain),
        "}",
        _THREADED_HEAD,
        "int rpb_simulate_populated" + args,
        *head,
        "    struct span s = {((uintptr_t)Y + PAGE - 1) & ~(uintptr_t)(PAGE - 1),",
        f"                     (uintptr_t)(Y + N * {p}) & ~(uintptr_t)(PAGE - 1), 0}};",
        "    pthread_t th;",
        "    int started = s.hi > s.lo && RPB_THREAD_CREATE(&th, 0, populate, &s) == 0;",
        f"    double stage[{8 * p}] __attribute__((aligned(64)));",
        *_step_lines(plans, n, m, p, W, stream),
        "    FENCE();",
        "    for (long t = N & ~7L; t < N; ++t)  /* the last N mod 8 samples */",
        f"        memcpy(Y + t * {p}, stage + (t & 7) * {p}, sizeof(double) * {p});",
        "    if (started && pthread_join(th, 0) != 0) return -1;",
        "    return started ? 1 + s.refused : 0;",
        "}",
        "",
    ]
    return "\n".join(body)


@cache
def _kernel_cover(n: int, m: int, p: int, packed: bytes, wide: bool, k: int = 0):
    """The states' order, the vector width W and the covers of the patterns. Of the
    states as given or with the coupled ones last (:func:`_order`), vectors of 4 or (where
    ``wide``: AVX-512) 8 doubles, with or without diagonals, the cover with the fewest
    vectors, counting a cover with diagonals (a read of the state across two of the
    previous step's stores, which stalls each step) as 1.25 and a vector of 8 as 1.5 (two
    8-wide loads a cycle against three 4-wide): the lumped and factored RPB loop takes
    coupled-last, 4, diagonals (257 vectors; 191 of 8 measured 10 % slower). Systems of up
    to ``_SMALL`` states (the rig's loops) take columns of 4 only: on them 8-wide vectors
    and diagonals measured slower. ``packed`` holds the patterns of A, B, C, D and, for
    ``k`` factored signals, of U (n, k) and V (k, n) (:func:`_factor_columns`); U is
    covered by columns."""
    flat = np.frombuffer(packed, dtype=bool)
    shapes = [(n, n), (n, m), (p, n), (p, m), (n, k), (k, n)]
    parts = np.split(flat, np.cumsum([a * b for a, b in shapes[:-1]]))
    mA, mB, mC, mD, mU, mV = (x.reshape(s) for x, s in zip(parts, shapes, strict=True))
    full = mA | ((mU.astype(int) @ mV.astype(int)) > 0)
    best = None
    for order in (np.arange(n), _order(full)):
        oA, oB, oC, oU = mA[np.ix_(order, order)], mB[order], mC[:, order], mU[order]
        pos = np.empty(n, dtype=int)
        pos[order] = np.arange(n)
        iV = [(i, int(j)) for i in range(k) for j in np.sort(pos[np.flatnonzero(mV[i])])]
        for W in (4, 8) if wide and n > _SMALL else (4,):
            for d in (False, True) if n > _SMALL else (False,):
                plans = (_cover(oA, W, d), _cover(oB, W, False), _cover(oC, W, d),
                         _cover(mD, W, False), _cover(oU, W, False), iV)  # fmt: skip
                vectors = sum(len(x) for x in plans[:5])
                cost = vectors * (1.5 if W == 8 else 1.0) * (1.25 if d else 1.0)
                if best is None or cost < best[0]:
                    best = (cost, order, W, plans)
    return best[1:]


@cache
def _kernel_plan(
    n: int, m: int, p: int, packed: bytes, wide: bool, k: int = 0, defines: tuple[str, ...] = ()
):
    """The compiled kernel of :func:`_kernel_cover`'s cover (C ``defines`` added to its
    build), the states' order and the gathers of the coefficient vectors; None without a
    compiler."""
    order, W, plans = _kernel_cover(n, m, p, packed, wide, k)
    src = _kernel_source(plans, n, m, p, W)
    lib = build_library(f"timesim-{n}-{m}-{p}", src, list(defines), _CFLAGS_KERNEL)
    if lib is None:
        return None
    fn = lib.rpb_simulate
    dbl = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    fn.argtypes = [ctypes.c_long, *[dbl] * 9]
    fn.restype = None
    populated = lib.rpb_simulate_populated
    populated.argtypes = fn.argtypes
    populated.restype = ctypes.c_int
    gathers = []
    for plan, rows in zip(plans[:5], (n, n, p, p, n), strict=True):
        r = np.array([[g * W + i for i in range(W)] for g, _, _, _ in plan], dtype=int)
        c = np.array([cols for _, _, _, cols in plan], dtype=int)
        keep = (c >= 0) & (r < rows)
        gathers.append((np.where(keep, r, 0), np.where(keep, c, 0), keep))
    iV = np.array(plans[5], dtype=int).reshape(-1, 2)
    return fn, populated, order, gathers, iV


def _vectors(M: np.ndarray, gather) -> np.ndarray:
    r, c, keep = gather
    if not keep.size:
        return np.zeros(8)
    return np.ascontiguousarray(np.where(keep, M[r, c], 0.0)).reshape(-1)


def _aligned_empty(N: int, p: int) -> np.ndarray:
    """An uninitialised (N, p) C-ordered array whose data start on a 64-byte boundary."""
    buf = np.empty(N * p + 8)
    off = (-buf.ctypes.data % 64) // 8
    return buf[off : off + N * p].reshape(N, p)


def _factor_columns(A: np.ndarray, W: int):
    """Groups of columns of the dense rows (those of :func:`_order`) that are multiples of
    one column u: A[dense, j] = v_j u for j in the group, to rounding (2e-16 relative on the
    RPB loop). Such a group adds u (s) with s = sum_j v_j x_j, one signal computed once
    per step, instead of each column; it pays where the columns span more than one vector
    of W rows and the group has at least 3 columns. In the RPB loop these are the
    excitation-to-plant couplings (the disturbance input matrix times each roller
    component's generator output map, rank 1 per component): 4 groups of 8-10 columns.
    Returns A without the groups' entries in the dense rows, U (n, k) and V (k, n), or
    None."""
    n = A.shape[0]
    dense = np.flatnonzero(np.count_nonzero(A, axis=1) > n // 4)
    if n <= _SMALL or dense.size <= W:
        return None
    sub = A[dense]
    cand = np.flatnonzero(np.count_nonzero(sub, axis=0) > W)
    if cand.size < 3:
        return None
    S = sub[:, cand]
    Dn = S / S[np.argmax(np.abs(S), axis=0), np.arange(cand.size)]  # each column by its pivot
    # columns on one grid point of the normalised values (and with one support) form a
    # group; a group cut by a grid line is only factored less, and each member is checked
    key = np.vstack([np.round(Dn * 1e11), S != 0]).T
    _, grp = np.unique(key, axis=0, return_inverse=True)
    found = []
    for g in range(int(grp.max()) + 1):
        members = np.flatnonzero(grp.reshape(-1) == g)
        if members.size >= 3:
            ok = np.max(np.abs(Dn[:, members] - Dn[:, members[:1]]), axis=0) <= 1e-13
            if np.count_nonzero(ok) >= 3:
                found.append(cand[members[ok]])
    if not found:
        return None
    Ar, U, V = A.copy(), np.zeros((n, len(found))), np.zeros((len(found), n))
    for i, cols in enumerate(found):
        blk = sub[:, cols]
        u = blk[:, np.argmax(np.linalg.norm(blk, axis=0))]
        U[dense, i] = u
        V[i, cols] = blk.T @ u / (u @ u)
        Ar[np.ix_(dense, cols)] = 0.0
    return Ar, U, V


def _outputs_pattern(
    A, B, C, D, u, x0, threads: int = 1, factor: bool = True, defines: tuple[str, ...] = (),
    info: dict | None = None,
):  # fmt: skip
    """The kernel generated for the nonzero pattern of these matrices (with the factored
    columns of :func:`_factor_columns` where ``factor``), or None. With ``threads=2`` the
    output's pages are faulted in by a second thread while the recursion runs
    (``rpb_simulate_populated``); the same sums in the same order, so the same outputs to
    the bit. ``defines``: C macros for the kernel's build (the tests' refusals of the
    thread and of the advice); ``info``, where given, gets ``thread_started`` and
    ``advice_refused``."""
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    fac = _factor_columns(A, 8 if _avx512() else 4) if factor else None
    Ar, U, V = (A, np.zeros((n, 0)), np.zeros((0, n))) if fac is None else fac
    masks = np.concatenate([(M != 0).ravel() for M in (Ar, B, C, D, U, V)]).tobytes()
    defines = (defines,) if isinstance(defines, str) else tuple(defines)
    plan = _kernel_plan(n, m, p, masks, _avx512(), U.shape[1], defines)
    if plan is None:
        return None
    fn, populated, o, gathers, iV = plan
    mats = (Ar[np.ix_(o, o)], B[o], C[:, o], D, U[o])
    vecs = [_vectors(M, g) for M, g in zip(mats, gathers, strict=True)]
    vs = V[:, o][iV[:, 0], iV[:, 1]] if iV.size else np.zeros(1)
    args = (np.ascontiguousarray(vs), np.ascontiguousarray(u), np.ascontiguousarray(x0[o]))
    if threads == 1:
        Y = np.empty((u.shape[0], p))
        fn(u.shape[0], *vecs, *args, Y)
        return Y
    Y = _aligned_empty(u.shape[0], p)
    started = populated(u.shape[0], *vecs, *args, Y)
    if started < 0:
        raise RuntimeError("the page-faulting thread of the time simulation could not be joined")
    if info is not None:
        info.update(thread_started=started > 0, advice_refused=started == 2)
    return Y


def _lumping(A: np.ndarray, B: np.ndarray, x0: np.ndarray) -> np.ndarray | None:
    """Class of every state in the coarsest partition of the states into classes whose
    members are equal at every step for every input (exact lumping), or None when every
    class has one member. Two states stay together while they start equal, have equal rows
    of B and, for every class, the same multiset of couplings to its members: then their
    next values are the same sum in exact arithmetic. The DSS loop with the plant equal to
    its design model holds the plant's and the parallel model's states twice (the same
    recursion on the same inputs, eq. 3-9), which the quotient computes once.

    Partition refinement with an order-free hash of each row's (class, value) pairs, then
    an exact check of the result on the sorted pairs themselves."""
    n = A.shape[0]
    start = np.hstack([x0[:, None], B]) + 0.0  # -0.0 as 0.0
    _, cls = np.unique(start.view(np.uint64), axis=0, return_inverse=True)
    cls = cls.reshape(-1)
    rows, cols = np.nonzero(A)
    if rows.size == 0:
        return None
    bits = A[rows, cols].view(np.uint64)
    first = np.r_[0, np.flatnonzero(np.diff(rows)) + 1]
    salt = np.random.default_rng(0).integers(1, 2**63, size=n, dtype=np.uint64)
    k = int(cls.max()) + 1
    with np.errstate(over="ignore"):
        while True:
            h = (salt[cls[cols]] ^ bits) * np.uint64(0x9E3779B97F4A7C15)
            h ^= h >> np.uint64(29)
            sig = np.zeros(n, np.uint64)
            sig[rows[first]] = np.add.reduceat(h * np.uint64(0xBF58476D1CE4E5B9), first)
            _, new = np.unique(np.c_[cls.astype(np.uint64), sig], axis=0, return_inverse=True)
            new = new.reshape(-1)
            if int(new.max()) + 1 == k:
                break
            cls, k = new, int(new.max()) + 1
    if k == n:
        return None
    # exact check: every member's sorted (class, value) pairs equal its class's first member's
    ccls = cls[cols]
    order = np.lexsort((bits, ccls, rows))
    sc, sv = ccls[order], bits[order]
    count = np.bincount(rows, minlength=n)
    start = np.r_[0, np.cumsum(count)[:-1]]
    _, first_of = np.unique(cls, return_index=True)
    rep = first_of[cls]
    if np.any(count != count[rep]):
        return None
    offs = np.arange(rows.size) - np.repeat(start, count)
    other = np.repeat(start[rep], count) + offs
    if np.any(sc != sc[other]) or np.any(sv != sv[other]):
        return None  # a hash collision: no lumping
    return cls


def _quotient(A, B, C, x0):
    """The lumped system (:func:`_lumping`) and its initial state, or the system itself.
    Entries of the members of a class are added (as dlsim adds their products with the
    equal states), so the outputs differ only by rounding."""
    if A.shape[0] <= _SMALL:
        return A, B, C, x0
    cls = _lumping(A, B, x0)
    if cls is None:
        return A, B, C, x0
    _, reps = np.unique(cls, return_index=True)
    rank = np.empty_like(reps)
    rank[np.argsort(reps)] = np.arange(reps.size)  # classes in their first members' order:
    reps = np.sort(reps)  # delay lines and dense rows stay as the cover expects them
    E = np.zeros((A.shape[0], reps.size))
    E[np.arange(A.shape[0]), rank[cls]] = 1.0
    return A[reps] @ E, B[reps], C @ E, x0[reps]


def _auto_threads(n: int, out_bytes: int) -> int:
    """2 where a second CPU is there to fault the output in, the output is large enough for
    that to pay for the thread and the recursion slow enough for the thread to stay ahead
    of it (more than ``_SMALL`` states: on the rig's loops it measured slower), else 1."""
    if n <= _SMALL or out_bytes < _POPULATE_BYTES:
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return 2 if cpus >= 2 else 1


def compiled_kernel_available() -> bool:
    """True when the C state recursion could be built and loaded on this machine."""
    return _kernel_plan(1, 1, 1, np.ones(4, bool).tobytes(), _avx512(), 0) is not None


def _outputs_blocks(A, B, C, D, u, x0) -> np.ndarray:
    N, m = u.shape
    n, p = A.shape[0], C.shape[0]
    L = max(1, int(np.ceil(np.sqrt(N))))
    K = -(-N // L)
    up = np.zeros((K * L, m))
    up[:N] = u
    UB = (up @ B.T).reshape(K, L, n)
    At = A.T.copy()
    Z = np.empty((K, L, n))  # forced response of each block from a zero start
    z = np.zeros((K, n))
    for i in range(L):
        Z[:, i] = z
        z = z @ At + UB[:, i]
    AL = np.linalg.matrix_power(A, L)
    S = np.empty((K, n))  # states at the block starts
    s = np.array(x0, dtype=float)
    for j in range(K):
        S[j] = s
        s = AL @ s + z[j]
    O = np.empty((L, p, n))  # C A^i: the free response of each block
    O[0] = C
    for i in range(1, L):
        O[i] = O[i - 1] @ A
    Y = Z.reshape(K * L, n) @ C.T + up @ D.T
    Y += (S @ O.reshape(L * p, n).T).reshape(K * L, p)
    return Y[:N]


def simulate_discrete(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    u: np.ndarray,
    x0: np.ndarray | None = None,
    method: str = "auto",
    threads: int | None = None,
) -> np.ndarray:
    """Outputs y (N, p) of the discrete system for inputs ``u`` (N, m) or (N,), from ``x0``
    (default 0): what ``scipy.signal.dlsim((A, B, C, D, dt), u)[1]`` returns.

    ``threads`` (compiled method only): 1 runs the recursion alone; 2 adds a thread that
    faults the output's pages in while the recursion runs (the same outputs to the bit);
    None takes 2 for systems of more than ``_SMALL`` states with outputs of at least
    ``_POPULATE_BYTES`` where this process may run on two or more CPUs, else 1."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    n = A.shape[0]
    if A.shape != (n, n) or B.shape != (n, u.shape[1]) or C.shape[1] != n:
        raise ValueError(f"inconsistent system: A {A.shape}, B {B.shape}, C {C.shape}, u {u.shape}")
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(n)
    if method not in ("auto", "c", "blocks"):
        raise ValueError(f"method must be 'auto', 'c' or 'blocks', got {method!r}")
    if threads not in (None, 1, 2):
        raise ValueError(f"threads must be None, 1 or 2, got {threads!r}")
    if u.shape[0] == 0 or n == 0 or C.shape[0] == 0:
        return u @ D.T
    if method != "blocks":
        y = None
        if n <= _MAX_STATES:
            Aq, Bq, Cq, xq = _quotient(A, B, C, x0)
            if threads is None:
                threads = _auto_threads(Aq.shape[0], u.shape[0] * C.shape[0] * 8)
            y = _outputs_pattern(Aq, Bq, Cq, D, u, xq, threads)
        if y is not None:
            return y
        if method == "c":
            raise RuntimeError("no working C compiler for the compiled time simulation")
    return _outputs_blocks(A, B, C, D, u, x0)
