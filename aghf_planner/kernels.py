"""Compiled kernels of a model, in C: the discrete action, its gradient and Hessian blocks, the
damped Newton system's banded solve, and RK4 along a path.

On the small arrays of a plan (13 to a few hundred intervals) numpy's cost is per call, not per
number: one Newton iteration made about 65 calls. A kernel does the same arithmetic in one call
over the grid. Its source is generated at derivation from the closed-form ``w``, ``dw/dz`` and
``d2w/dz2`` and the system's dynamics (sympy's C printer, strict; every symbol printed as
``z[i]``, ``x[i]``, ``u[i]`` or a generated temporary, and the printed text checked to hold
nothing but those and C's math functions, so no text of a user's system is in it), cached with
the model, compiled once per machine by the C compiler (``$CC``, else ``cc``) into the model
cache's folder and loaded from there only, when its bytes hash to what the compiler wrote (it
is code: see :mod:`aghf_planner.model_cache`). Without a compiler, with the cache off or with
``AGHF_KERNELS=off`` the numpy path runs; the two agree to rounding (``test/test_kernels.py``).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import re
import shlex
import shutil
import stat
import subprocess
import tempfile
import threading

import numpy as np

from . import model_cache

log = logging.getLogger(__name__)

ENV = 'AGHF_KERNELS'
COMPILE_TIMEOUT = 60.0
"""Seconds the C compiler may take for one kernel before the numpy path is used instead."""
MAX_SOURCE_BYTES = 1 << 20
"""A kernel whose source would be larger than this is not generated (the numpy path runs)."""
FLAGS = ('-O2', '-ffp-contract=off', '-fPIC', '-shared')
"""The compiler's options: IEEE arithmetic as numpy's (no -ffast-math, no fused multiply-adds)."""

_TEMPLATE = """\
/* aghf_planner kernel: generated from a model's closed form; n = {n} */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#define NX {n}
#define NZ (2 * NX)
#define NS {ns}
#define NU {nu}

const int aghf_sizes[3] = {{NX, NS, NU}};  /* checked against the model's when loaded */

/* min, max and sign that keep a NaN, as numpy's do (fmin, fmax and the comparisons drop it) */
static double aghf_min(double a, double b) {{ return a != a || b != b ? NAN : a < b ? a : b; }}
static double aghf_max(double a, double b) {{ return a != a || b != b ? NAN : a > b ? a : b; }}
static double aghf_sign(double a) {{ return a != a ? NAN : (double)((a > 0) - (a < 0)); }}

static void point_w(const double *z, double *w)
{{
{w_body}
}}

static void point_wjs(const double *z, double *w, double *J, double *S)
{{
{wjs_body}
}}

/* The discrete action sum_k dt_k sum_i d_i (w_i - shift_ki)^2 at the midpoints. */
double aghf_action(long N, const double *X, const double *dt, const double *d,
                   const double *shift)
{{
    double z[NZ], w[NX] = {{0}}, A = 0.0;
    for (long k = 0; k + 1 < N; ++k) {{
        const double *a = X + k * NX, *b = a + NX, *s = shift + k * NX;
        double inv = 1.0 / dt[k], cost = 0.0;
        for (int i = 0; i < NX; ++i) {{
            z[i] = (a[i] + b[i]) * 0.5;
            z[NX + i] = (b[i] - a[i]) * inv;
        }}
        point_w(z, w);
        for (int i = 0; i < NX; ++i) {{
            double e = w[i] - s[i];
            cost += e * e * d[i];
        }}
        A += dt[k] * cost;
    }}
    return A;
}}

/* The gradient (N, NX) and, when blocks is not NULL, each interval's (2 NX, 2 NX) Hessian
   block of dt_k L in (x_k, x_k+1). Returns 0 when out of memory (J, S and H are on the heap:
   S alone is 32 NX^3 bytes), else 1. */
int aghf_gradient(long N, const double *X, const double *dt, const double *d,
                  const double *shift, double *g, double *blocks)
{{
    double z[NZ], w[NX] = {{0}}, dw2[NX], gL[NZ], c[2 * NX];
    double *J = calloc(NX * NZ, sizeof(double)), *S = calloc(NX * NZ * NZ, sizeof(double));
    double *H = malloc(sizeof(double) * NZ * NZ);
    if (!J || !S || !H) {{
        free(J);
        free(S);
        free(H);
        return 0;
    }}
    memset(g, 0, sizeof(double) * N * NX);
    for (long k = 0; k + 1 < N; ++k) {{
        const double *a = X + k * NX, *b = a + NX, *s = shift + k * NX;
        double h = dt[k], inv = 1.0 / h;
        for (int i = 0; i < NX; ++i) {{
            z[i] = (a[i] + b[i]) * 0.5;
            z[NX + i] = (b[i] - a[i]) * inv;
        }}
        point_wjs(z, w, J, S);
        for (int i = 0; i < NX; ++i)
            dw2[i] = (w[i] - s[i]) * (2.0 * d[i]);
        for (int p = 0; p < NZ; ++p) {{
            double acc = 0.0;
            for (int i = 0; i < NX; ++i)
                acc += dw2[i] * J[i * NZ + p];
            gL[p] = acc;
        }}
        for (int j = 0; j < NX; ++j) {{
            double half = 0.5 * h * gL[j];
            g[k * NX + j] += half - gL[NX + j];
            g[(k + 1) * NX + j] += half + gL[NX + j];
        }}
        if (!blocks)
            continue;
        for (int p = 0; p < NZ; ++p)
            for (int q = 0; q < NZ; ++q) {{
                double acc = 0.0;
                for (int i = 0; i < NX; ++i)
                    acc += J[i * NZ + p] * (2.0 * d[i]) * J[i * NZ + q]
                           + dw2[i] * S[(i * NZ + p) * NZ + q];
                H[p * NZ + q] = acc;
            }}
        /* (x_k, x_k+1) -> (midpoint, slope): the slope's factor -1/dt or 1/dt per side */
        for (int r = 0; r < NX; ++r) {{
            c[r] = -inv;
            c[NX + r] = inv;
        }}
        double *B = blocks + k * 4 * NX * NX;
        for (int r = 0; r < NZ; ++r) {{
            int ri = r % NX;
            for (int q = 0; q < NZ; ++q) {{
                int qi = q % NX;
                B[r * NZ + q] = h * (0.25 * H[ri * NZ + qi] + 0.5 * c[q] * H[ri * NZ + NX + qi]
                                     + 0.5 * c[r] * H[(NX + ri) * NZ + qi]
                                     + c[r] * c[q] * H[(NX + ri) * NZ + NX + qi]);
            }}
        }}
    }}
    free(J);
    free(S);
    free(H);
    return 1;
}}

/* RK4 along a path of NS states from out[0..NS), s steps per interval, the M inputs linear in
   time on each interval (U: N x M), the states at the nodes into out (N x NS). */
static void rk4_path(void (*f)(const double *, const double *, double *), int M, long N,
                     const double *t, const double *U, long s, double *out)
{{
    double x[NS], k1[NS], k2[NS], k3[NS], k4[NS], y[NS], p[NX + NS], q[NX + NS], r[NX + NS],
           du[NX + NS];
    for (int i = 0; i < NS; ++i)
        x[i] = out[i];
    for (long k = 1; k < N; ++k) {{
        const double *a = U + (k - 1) * M, *b = U + k * M;
        double h = (t[k] - t[k - 1]) / s;
        for (int m = 0; m < M; ++m)
            du[m] = (b[m] - a[m]) / s;
        for (long j = 0; j < s; ++j) {{
            for (int m = 0; m < M; ++m) {{
                p[m] = a[m] + j * du[m];
                q[m] = p[m] + 0.5 * du[m];
                r[m] = p[m] + du[m];
            }}
            f(x, p, k1);
            for (int i = 0; i < NS; ++i)
                y[i] = x[i] + 0.5 * h * k1[i];
            f(y, q, k2);
            for (int i = 0; i < NS; ++i)
                y[i] = x[i] + 0.5 * h * k2[i];
            f(y, q, k3);
            for (int i = 0; i < NS; ++i)
                y[i] = x[i] + h * k3[i];
            f(y, r, k4);
            for (int i = 0; i < NS; ++i)
                x[i] = x[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        }}
        for (int i = 0; i < NS; ++i)
            out[k * NS + i] = x[i];
    }}
}}

static void dynamics(const double *x, const double *u, double *out)
{{
{dynamics_body}
}}

static void slip_dynamics(const double *x, const double *u, double *out)
{{
{slip_body}
}}

/* The path of the true dynamics (slip 0: M = NU controls) or of the controls and the slip
   (slip 1: M = NS inputs). */
void aghf_path(int slip, long N, const double *t, const double *U, long s, double *out)
{{
    if (slip)
        rk4_path(slip_dynamics, NS, N, t, U, s, out);
    else
        rk4_path(dynamics, NU, N, t, U, s, out);
}}

/* Solve (H + diag(shift)) x = g on the free entries (a held entry's row and column are the
   identity's), H summed from the intervals' blocks: Cholesky when the matrix is positive
   definite, else Gaussian elimination with partial pivoting (both on the band, bandwidth
   bw = 2 NX - 1). Returns 1 (Cholesky), 2 (elimination) or 0 (out of memory). */
int aghf_solve(long N, const double *blocks, const double *free_, const double *shift,
               const double *g, double *x)
{{
    const long size = N * NX, k = 2 * NX - 1, w = 3 * k + 1;
    /* row i of A holds the columns i - k ... i + 2k (the last k for the elimination's fill) */
    double *A = calloc((size_t)(size * w), sizeof(double));
    double *L = malloc(sizeof(double) * (size_t)(size * (k + 1)));
    if (!A || !L) {{
        free(A);
        free(L);
        return 0;
    }}
    for (long b = 0; b + 1 < N; ++b) {{
        const double *B = blocks + b * 4 * NX * NX;
        for (int r = 0; r < NZ; ++r) {{
            long row = b * NX + r;
            if (free_[row] == 0.0)
                continue;
            for (int q = 0; q < NZ; ++q) {{
                long col = b * NX + q;
                if (free_[col] != 0.0)
                    A[row * w + col - row + k] += B[r * NZ + q];
            }}
        }}
    }}
    for (long i = 0; i < size; ++i) {{
        A[i * w + k] += free_[i] != 0.0 ? shift[i] : 1.0;
        x[i] = g[i];
    }}
    /* Cholesky, L (lower) row by row: L[i][i - c] for c = i - k ... i */
    int definite = 1;
    for (long i = 0; i < size && definite; ++i) {{
        long c0 = i - k > 0 ? i - k : 0;
        for (long c = c0; c <= i; ++c) {{
            double sum = A[i * w + c - i + k];
            for (long p = c0; p < c; ++p)
                sum -= L[i * (k + 1) + i - p] * L[c * (k + 1) + c - p];
            if (c < i) {{
                L[i * (k + 1) + i - c] = sum / L[c * (k + 1)];
            }} else if (sum > 0.0) {{
                L[i * (k + 1)] = sqrt(sum);
            }} else {{
                definite = 0;  /* also for a NaN */
                break;
            }}
        }}
    }}
    if (definite) {{
        for (long i = 0; i < size; ++i) {{
            double sum = x[i];
            for (long p = i - k > 0 ? i - k : 0; p < i; ++p)
                sum -= L[i * (k + 1) + i - p] * x[p];
            x[i] = sum / L[i * (k + 1)];
        }}
        for (long i = size - 1; i >= 0; --i) {{
            double sum = x[i];
            for (long q = i + 1; q <= i + k && q < size; ++q)
                sum -= L[q * (k + 1) + q - i] * x[q];
            x[i] = sum / L[i * (k + 1)];
        }}
        free(A);
        free(L);
        return 1;
    }}
    for (long j = 0; j < size; ++j) {{
        long last = j + k < size - 1 ? j + k : size - 1;
        long end = j + 2 * k < size - 1 ? j + 2 * k : size - 1;
        long pivot = j;
        double best = fabs(A[j * w + k]);
        for (long r = j + 1; r <= last; ++r)
            if (fabs(A[r * w + j - r + k]) > best) {{
                best = fabs(A[r * w + j - r + k]);
                pivot = r;
            }}
        if (pivot != j) {{
            for (long c = j; c <= end; ++c) {{
                double t = A[j * w + c - j + k];
                A[j * w + c - j + k] = A[pivot * w + c - pivot + k];
                A[pivot * w + c - pivot + k] = t;
            }}
            double t = x[j];
            x[j] = x[pivot];
            x[pivot] = t;
        }}
        for (long r = j + 1; r <= last; ++r) {{
            double l = A[r * w + j - r + k] / A[j * w + k];
            if (l == 0.0)
                continue;
            for (long c = j + 1; c <= end; ++c)
                A[r * w + c - r + k] -= l * A[j * w + c - j + k];
            x[r] -= l * x[j];
        }}
    }}
    for (long j = size - 1; j >= 0; --j) {{
        double sum = x[j];
        for (long c = j + 1; c <= j + 2 * k && c < size; ++c)
            sum -= A[j * w + c - j + k] * x[c];
        x[j] = sum / A[j * w + k];
    }}
    free(A);
    free(L);
    return 2;
}}
"""


def kernel_source(w: list, jac: list, hess: list, z: list, dynamics: tuple, slip: tuple
                  ) -> str | None:
    """The C source of a model's kernel from its closed form (sympy expressions in ``z``):
    ``w`` (n), ``jac`` (n x 2n, row-major) and ``hess`` (n x 2n x 2n); and of the system's
    ``dynamics`` and ``slip`` dynamics, each ``(states, inputs, expressions)``. None when an
    expression has no C form (sympy's printer is strict) or the source would be too large."""
    n = len(w)
    try:
        w_body = _assignments([('w', i, e) for i, e in enumerate(w)], {'z': z})
        entries = ([('w', i, e) for i, e in enumerate(w)]
                   + [('J', i, e) for i, e in enumerate(jac)]
                   + [('S', i, e) for i, e in enumerate(hess)])
        wjs_body = _assignments(entries, {'z': z})
        dynamics_body, slip_body = (
            _assignments([('out', i, e) for i, e in enumerate(f)], {'x': x, 'u': u}, True)
            for x, u, f in (dynamics, slip))
    except (NotImplementedError, KeyError, TypeError, ValueError) as exc:  # strict printer
        log.info('no kernel: %s', str(exc).splitlines()[0])
        return None
    source = _TEMPLATE.format(n=n, ns=len(dynamics[0]), nu=len(dynamics[1]), w_body=w_body,
                              wjs_body=wjs_body, dynamics_body=dynamics_body,
                              slip_body=slip_body)
    return source if len(source) <= MAX_SOURCE_BYTES else None


def _assignments(entries: list, arguments: dict[str, list], dense: bool = False) -> str:
    """C statements setting ``array[index] = expression`` for the non-zero entries (every entry
    when ``dense``), their common subexpressions first (as ``const double t<i>``); the symbols
    of ``arguments[name]`` are printed as ``name[i]``."""
    import sympy

    from . import codegen

    nonzero = [(array, i, e) for array, i, e in entries if dense or e != 0]
    temps = sympy.numbered_symbols('__aghf_kernel_t')
    replacements, reduced = sympy.cse([sympy.sympify(e, strict=True) for _, _, e in nonzero],
                                      symbols=temps)
    names = {sym: f'{name}[{i}]' for name, symbols in arguments.items()
             for i, sym in enumerate(symbols)}
    names.update({sym: f't{i}' for i, (sym, _) in enumerate(replacements)})
    printer = codegen.CPrinter(names)

    def code(expr) -> str:
        text = printer.doprint(expr)
        stray = set(re.findall(r'(?<![\w.])[A-Za-z_]\w*', text, re.ASCII)) - set(arguments)
        if (any(not re.fullmatch(r't\d+', name) for name in stray - _C_NAMES)
                or not _C_TEXT.fullmatch(text) or '//' in text or '/*' in text):
            raise ValueError(f'the C printer wrote {text[:80]!r}, not only arithmetic')
        return text

    lines = [f'    const double {names[sym]} = {code(e)};' for sym, e in replacements]
    lines += [f'    {array}[{i}] = {code(e)};' for (array, i, _), e in zip(nonzero, reduced)]
    lines += [f'    (void){name};' for name in arguments]
    return '\n'.join(lines)


_C_NAMES = frozenset({
    'aghf_min', 'aghf_max', 'aghf_sign',
    'sin', 'cos', 'tan', 'asin', 'acos', 'atan', 'atan2', 'sinh', 'cosh', 'tanh', 'asinh',
    'acosh', 'atanh', 'exp', 'log', 'log2', 'log10', 'log1p', 'expm1', 'sqrt', 'pow', 'fabs',
    'floor', 'ceil', 'hypot', 'M_PI', 'M_E', 'HUGE_VAL', 'NAN', 'INFINITY'})
"""The names printed expressions may use besides their arguments and temporaries: C's math
functions and constants."""
_C_TEXT = re.compile(r'[\w\s.+\-*/(),\[\]<>=!?:&|]*', re.ASCII)
"""The characters of a printed expression: no quote, brace, semicolon, ``#`` or comment."""


class Kernel:
    """A loaded kernel: a curve's action, gradient and Hessian blocks, the damped Newton
    system's solve, and RK4 paths."""

    def __init__(self, library: ctypes.CDLL, n: int, states: int, controls: int):
        self.n, self._widths = n, {False: controls, True: states}  # the path's inputs
        self._library = library  # keeps the shared object loaded
        built = tuple((ctypes.c_int * 3).in_dll(library, 'aghf_sizes'))
        if built != (n, states, controls):
            raise ValueError(f'kernel of sizes {built}, not {(n, states, controls)}')
        p, long_ = ctypes.c_void_p, ctypes.c_long
        self._action = library.aghf_action
        self._action.argtypes = [long_, p, p, p, p]
        self._action.restype = ctypes.c_double
        self._gradient = library.aghf_gradient
        self._gradient.argtypes = [long_, p, p, p, p, p, p]
        self._gradient.restype = ctypes.c_int
        self._solve = library.aghf_solve
        self._solve.argtypes = [long_, p, p, p, p, p]
        self._solve.restype = ctypes.c_int
        self._path = library.aghf_path
        self._path.argtypes = [ctypes.c_int, long_, p, p, long_, p]
        self._path.restype = None

    def action(self, X: np.ndarray, dt: np.ndarray, d: np.ndarray, shift: np.ndarray) -> float:
        """The discrete action of curve ``X`` (N, n)."""
        X, dt, d, shift = self._curve(X, dt, d, shift)
        return self._action(len(X), X.ctypes.data, dt.ctypes.data, d.ctypes.data,
                            shift.ctypes.data)

    def gradient(self, X: np.ndarray, dt: np.ndarray, d: np.ndarray, shift: np.ndarray,
                 with_hessian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The gradient (N, n) and, when asked, the Hessian blocks (N-1, 2n, 2n)."""
        X, dt, d, shift = self._curve(X, dt, d, shift)
        N, n = X.shape
        g = np.empty((N, n))
        blocks = np.empty((N - 1, 2 * n, 2 * n)) if with_hessian else None
        if not self._gradient(N, X.ctypes.data, dt.ctypes.data, d.ctypes.data,
                              shift.ctypes.data, g.ctypes.data,
                              None if blocks is None else blocks.ctypes.data):
            raise MemoryError('kernel: no memory for the Hessian')
        return g, blocks

    def solve(self, blocks: np.ndarray, free: np.ndarray, shift: np.ndarray,
              g: np.ndarray) -> np.ndarray:
        """``x`` with ``(H + diag(shift)) x = g`` on the free entries (``x = g`` on held ones),
        ``H`` from the Hessian ``blocks``: Cholesky, else elimination with pivoting."""
        blocks, free, shift, g = _c(blocks), _c(free), _c(shift), _c(g)
        size = free.size
        if (size % self.n or blocks.shape != (size // self.n - 1, 2 * self.n, 2 * self.n)
                or shift.shape != (size,) or g.shape != (size,)):
            raise ValueError('kernel: the blocks, free entries, shift and right side do not fit')
        x = np.empty(size)
        if not self._solve(size // self.n, blocks.ctypes.data, free.ctypes.data,
                           shift.ctypes.data, g.ctypes.data, x.ctypes.data):
            raise MemoryError('kernel: no memory for the banded solve')
        return x

    def path(self, slip: bool, x0: np.ndarray, time: np.ndarray, inputs: np.ndarray,
             substeps: int) -> np.ndarray:
        """The states at the nodes of RK4 along ``time`` (see :func:`.extraction.drive`);
        rows after the path leaves the dynamics' domain are not finite."""
        time, inputs = _c(time), _c(inputs)
        if (time.ndim != 1 or inputs.shape != (len(time), self._widths[slip])
                or np.shape(x0) != (self._widths[True],)):
            raise ValueError('kernel: the start, times and inputs of the path do not fit')
        out = np.empty((len(time), len(x0)))
        out[0] = x0
        self._path(int(slip), len(time), time.ctypes.data, inputs.ctypes.data, int(substeps),
                   out.ctypes.data)
        return out

    def _curve(self, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        """The curve, grid steps, weights and shift as C arrays, their shapes checked (the C
        code trusts them)."""
        X, dt, d, shift = (_c(a) for a in arrays)
        N = len(X)
        if (N < 2 or X.shape != (N, self.n) or dt.shape != (N - 1,) or d.shape != (self.n,)
                or shift.shape != (N - 1, self.n)):
            raise ValueError('kernel: the curve, grid, weights and shift do not fit')
        return X, dt, d, shift


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


_LOADED: dict[str, Kernel | None] = {}
_LOCK = threading.Lock()


def enabled() -> bool:
    """Whether kernels may be used: not turned off by ``AGHF_KERNELS``."""
    return os.environ.get(ENV, '').strip().lower() not in model_cache.OFF


def load(source: str | None, n: int, states: int, controls: int) -> Kernel | None:
    """The kernel of ``source`` (for ``n`` curve components, ``states`` and ``controls``
    of the system), compiled into the cache folder the first time on this machine;
    None when kernels are off, there is no source, cache folder or compiler, or it fails."""
    if source is None or not enabled():
        return None
    if source in _LOADED:  # by the text itself: a str keeps its hash, the lookup is cheap
        return _LOADED[source]
    with _LOCK:
        if source not in _LOADED:
            _LOADED[source] = _load(source, (n, states, controls))
        return _LOADED[source]


def compiler() -> list[str] | None:
    """The C compiler's command: ``$CC`` (split as a shell would), else ``cc``; None if absent."""
    try:
        command = shlex.split(os.environ.get('CC', '').strip() or 'cc')
    except ValueError:  # an unbalanced quote
        return None
    path = shutil.which(command[0]) if command else None
    return None if path is None else [path, *command[1:]]


def _load(source: str, sizes: tuple[int, int, int]) -> Kernel | None:
    folder = model_cache.cache_dir()
    command = compiler()
    if folder is None or command is None:
        log.info('kernels: %s; the numpy path runs',
                 'no model cache folder' if folder is None else 'no C compiler (CC, cc)')
        return None
    tag = hashlib.sha256('\n'.join([source, platform.machine(), *command, *FLAGS]).encode()
                         ).hexdigest()
    path = folder / f'kernel-{tag[:40]}.so'
    kernel = _open(path, tag, sizes)
    if kernel is None and _compile(source, command, folder, path, tag):
        kernel = _open(path, tag, sizes)
    return kernel


MAX_KERNEL_BYTES = 64 << 20


def _open(path, tag: str, sizes: tuple[int, int, int]) -> Kernel | None:
    """The kernel in ``path`` when it is a regular file of this user that only it can write and
    its bytes are those the compiler wrote (their hash is a cache entry of its own: a damaged
    shared object can crash the process that loads it, so it is never loaded)."""
    expected = model_cache.load('kernel', tag)
    if not isinstance(expected, dict) or not isinstance(expected.get('sha256'), str):
        return None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:  # absent, or a symbolic link
        return None
    with os.fdopen(fd, 'rb') as file:
        problem = model_cache.unsafe(os.fstat(fd), stat.S_ISREG)
        if problem:
            log.warning('kernel %s: %s; not used', path, problem)
            return None
        digest = hashlib.sha256(file.read(MAX_KERNEL_BYTES + 1)).hexdigest()
    if digest != expected['sha256']:
        log.info('kernel %s: damaged (not what the compiler wrote); compiling it again',
                 path.name)
        return None
    try:
        return Kernel(ctypes.CDLL(str(path)), *sizes)
    except (OSError, AttributeError, ValueError) as exc:  # not loadable here, or not a kernel
        log.info('kernel %s: not loadable (%s); the numpy path runs', path.name, exc)
        return None


def _compile(source: str, compiler: list[str], folder, path, tag: str) -> bool:
    """Compile ``source`` (from standard input: the output does not name a temporary file) to
    a temporary file renamed into place, so that a reader sees a whole kernel or none, and
    record the hash of its bytes; False when the compiler fails."""
    try:
        fd, temp = tempfile.mkstemp(prefix='.tmp-', suffix='.so', dir=folder)
        os.close(fd)
    except OSError as exc:
        log.info('kernel: not compiled (%s); the numpy path runs', exc)
        return False
    try:
        done = subprocess.run([*compiler, *FLAGS, '-x', 'c', '-', '-o', temp, '-lm'],
                              input=source, capture_output=True, text=True,
                              timeout=COMPILE_TIMEOUT, check=False)
        if done.returncode != 0:
            log.info('kernel: the compiler failed (%s); the numpy path runs',
                     (done.stderr.strip().splitlines() or ['no message'])[-1])
            return False
        os.chmod(temp, 0o700)
        with open(temp, 'rb') as file:
            digest = hashlib.sha256(file.read()).hexdigest()
        os.replace(temp, path)
        return model_cache.store('kernel', tag, {'sha256': digest})
    except (OSError, subprocess.SubprocessError) as exc:
        log.info('kernel: not compiled (%s); the numpy path runs', exc)
        return False
    finally:
        try:
            os.unlink(temp)
        except OSError:
            pass


__all__ = ['ENV', 'Kernel', 'compiler', 'enabled', 'kernel_source', 'load']
