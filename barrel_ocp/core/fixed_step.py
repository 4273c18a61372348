"""The fixed-step path of the hybrid integrator: classical Runge-Kutta (RK4) chunks with
the CVODES chunks' interface, its stability limit, its local-error estimate, and the
compilation of a mode's functions with the system's C compiler (cached on disk).

RK4 on x' = f(t, x) with step h:

    k1 = f(t, x), k2 = f(t + h/2, x + h/2 k1), k3 = f(t + h/2, x + h/2 k2),
    k4 = f(t + h, x + h k3),  x+ = x + h/6 (k1 + 2 k2 + 2 k3 + k4)

has the local error O(h^5) and the global error O(h^4). On x' = lambda x one step
multiplies x by R(h lambda), R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24: the step is stable
while |R(h lambda)| <= 1 for every eigenvalue lambda of the Jacobian (h |lambda| < 2.785
on the negative real axis, < 2.828 on the imaginary axis). Eigenvalues with Re >= 0 are
the model's own growth (an unstable equilibrium), not a limit of the method.

Local error: one output interval integrated with n steps and again with 2n steps; the
difference times 16/15 estimates the n-step result's error (Richardson: the error of a
fourth-order method falls 16-fold when the step halves).

Compilation: CasADi's CodeGenerator writes the functions as C, and scan.c (the chunk and
the piece between events as C loops over the generated step and guards, `CompiledScan`)
is compiled with them; the C compiler (`$CC`, else gcc, else cc) builds a shared library
in the cache directory
($XDG_CACHE_HOME/barrel-ocp, else ~/.cache/barrel-ocp; $BARREL_OCP_CACHE overrides), named
by a hash of the source, the compiler and its flags, so a second run of the same model
loads the library without compiling. Without a compiler the functions run interpreted
(one line on stderr says so).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

#: Compiler flags: -O1 runs these straight-line functions about as fast as -O2/-O3 (the
#: elevation axis's RK4 interval) and compiles faster; a source above LARGE_SOURCE
#: characters (the ISO 8608 road's harmonic sum written out in every function: -O1 took
#: about 50 s per mode) is compiled with -O0 (about 9 s). Functions called once per event
#: (the resets, the largest: -O1 took 24 s for one on the elevation axis, -O0 2.3 s) are
#: compiled apart with COLD_CFLAGS.
CFLAGS = ("-O1", "-fPIC", "-shared")
COLD_CFLAGS = ("-O0", "-fPIC", "-shared")
LARGE_SOURCE = 2_000_000
#: The default largest RK4 step [s] (the thesis's fixed step).
DEFAULT_STEP_S = 5e-4
#: The default step is at most this fraction of the stability limit at the start.
STABILITY_MARGIN = 0.5
#: An interval that the step and its half both miss is integrated with REFINE times the
#: steps (checked against 2 REFINE) before CVODES takes it. On the elevation axis's ISO
#: 8608 road these are the steep switches of the friction feed-forward filter's tanh sign:
#: at 4x / 16x / 64x the steps their errors were 12-36 / 3-9 / <= 0.74 x the tolerance, so
#: 16x with its 32x check passes (32x's error is 1/16 of 16x's) at about 0.2 ms an interval
#: against CVODES's 1.7 ms.
REFINE = 16

_said: set = set()


def _say_once(msg: str):
    if msg not in _said:
        _said.add(msg)
        sys.stderr.write(msg + "\n")


# ---- RK4 ---------------------------------------------------------------------------------
def rk4_part(ode, xs, p_extra, u, n: int, name="bo_part") -> ca.Function:
    """Function (x0, p = [p; t0; h], u) -> xf: n RK4 steps of h/n from t0 on
    xs' = ode(t, xs) (the CVODES 'part' integrator's interface). `ode(t, xs)`: SX in the
    symbols xs, p (its first entries of p), u; `p_extra` the SX parameter vector."""
    t0, h = ca.SX.sym("t0"), ca.SX.sym("h")
    x, hh = xs, h / n
    for i in range(n):
        t = t0 + i * hh
        k1 = ode(t, x)
        k2 = ode(t + hh / 2, x + hh / 2 * k1)
        k3 = ode(t + hh / 2, x + hh / 2 * k2)
        k4 = ode(t + hh, x + hh * k3)
        x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [xs, ca.vertcat(p_extra, t0, h), u], [x], ["x0", "p", "u"],
                       ["xf"], {"cse": True})


def repeat_steps(step: ca.Function, n: int, npar: int, name="rk4_part") -> ca.Function:
    """Function (x0, p = [p; t0; h], u) -> xf: `step` (one step of h, same interface)
    n times with h/n (the compiled code holds one step; this composes the calls)."""
    x0, pp = ca.MX.sym("x0", step.size1_in(0)), ca.MX.sym("p", npar + 2)
    u = ca.MX.sym("u", step.size1_in(2))
    p, t0, hh = pp[:npar], pp[npar], pp[npar + 1] / n
    x = x0
    for i in range(n):
        x = step(x, ca.vertcat(p, t0 + i * hh, hh), u)
    return ca.Function(name, [x0, pp, u], [x], ["x0", "p", "u"], ["xf"])


def rk4_chunk(part: ca.Function, M: int, dt: float, npar: int) -> ca.Function:
    """Function (x0, p = [p; t0], u (nu, M)) -> xf (nx, M): `part` over M output intervals
    of dt (a CasADi mapaccum: the CVODES chunk integrator's interface)."""
    x0 = ca.MX.sym("x0", part.size1_in(0))
    pp = ca.MX.sym("p", npar + 1)
    U = ca.MX.sym("u", part.size1_in(2), M)
    P = ca.vertcat(ca.repmat(pp[:npar], 1, M), pp[npar] + ca.DM(dt * np.arange(M)).T,
                   ca.DM.ones(1, M) * dt)
    xf = part.mapaccum("acc", M)(x0, P, U)
    return ca.Function("rk4_chunk", [x0, pp, U], [xf], ["x0", "p", "u"], ["xf"])


def stability_factor(z) -> np.ndarray:
    """|R(z)| of RK4 (the growth of one step on x' = lambda x, z = h lambda)."""
    z = np.asarray(z, complex)
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


_RAYS = np.linspace(0.0, 3.0, 151)[1:]       # the region lies within |z| < 2.97
#: The smallest |z| on the boundary of RK4's stability region in the left half-plane
#: (at arg z = 123 deg; 2.785 on the negative real axis, 2.828 on the imaginary axis):
#: a step with h max|lambda| below it is stable whatever the eigenvalues' directions.
SAFE_RADIUS = 2.615


def stability_limit(eigenvalues) -> float:
    """The largest step h [s] with |R(h lambda)| <= 1 for every eigenvalue with Re < 0:
    on each eigenvalue's ray the first |z| where |R| exceeds 1 (a scan in steps of 0.02,
    then bisection to 1e-6); inf if there is none."""
    lam = np.asarray(eigenvalues, complex).ravel()
    lam = lam[(lam.real < 0) & (lam.imag >= 0)]        # one of each conjugate pair
    if not len(lam):
        return float("inf")
    d = lam / np.abs(lam)
    bad = stability_factor(_RAYS[:, None] * d[None, :]) > 1 + 1e-12
    first = np.where(bad.any(axis=0), bad.argmax(axis=0), len(_RAYS) - 1)
    lo, hi = np.where(first > 0, _RAYS[first - 1], 0.0), _RAYS[first]
    for _ in range(15):
        mid = 0.5 * (lo + hi)
        out = stability_factor(mid * d) > 1 + 1e-12
        lo, hi = np.where(out, lo, mid), np.where(out, mid, hi)
    return float(np.min(lo / np.abs(lam)))


# ---- the compiled chunk ------------------------------------------------------------------
def scan_source() -> str:
    """scan.c: the RK4 chunk with its event loop's checks, stopping at the first candidate
    crossing (compiled after a mode's generated bo_step and bo_g)."""
    return (resources.files(__package__) / "scan.c").read_text()


class CompiledScan:
    """scan.c of a mode's library on numpy arrays: the chunk (`__call__`), the piece
    between events (`piece`), the guards at a point (`guards`) and the Jacobian
    (`jacobian`). The sizes, the run's
    constants and the buffers are given to C once (`bo_new`); a call copies its inputs
    into the buffers and passes what changes (ctypes converts each argument: 5 us for an
    array's address, so none is passed per call). Chunks of up to M intervals."""

    def __init__(self, so: Path, nx: int, npar: int, nu: int, ng: int, M: int, stride: int,
                 nominal, lower, rtol: float, atol: float, abstol: float, event_tol: float,
                 hermite):
        self._lib = lib = ctypes.CDLL(str(so))
        i, d, v = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
        lib.bo_new.restype = v
        lib.bo_new.argtypes = [i] * 5 + [v] * 3 + [i] + [d] * 4 + [v] * 18
        lib.bo_free.argtypes = [v]
        lib.bo_scan.restype = i
        lib.bo_scan.argtypes = [v, d, i, d, i, i, v]
        lib.bo_piece.argtypes = [v, d, d, i, i]
        lib.bo_guard_values.argtypes = [v, d]
        lib.bo_jacobian.argtypes = [v, d]
        lib.bo_candidate.restype = i
        lib.bo_candidate.argtypes = [d] * 6 + [v, i]
        self.M, self._ng, self._stride = M, ng, stride
        g1 = max(ng, 1)
        # row i of a 2-D buffer = column i of the CasADi (column-major) layout
        b = self._b = {
            "nominal": np.ascontiguousarray(nominal, float),
            "lower": np.ascontiguousarray(lower, float),
            "herm": np.ascontiguousarray(hermite, float),
            "x0": np.empty(nx), "p": np.empty(npar), "U": np.empty((M + 1, nu)),
            "u": np.empty(nu), "X": np.empty((M, nx)), "G": np.empty((M + 1, g1)),
            "GD": np.empty((M + 1, g1)), "N": np.empty((M + 1, g1)),
            "err": np.empty(M), "low": np.empty(M),
            "xf": np.empty(nx), "xfine": np.empty(nx), "perr": np.zeros((1, 1)),
            "g": np.empty(g1), "gd": np.empty(g1), "noise": np.empty(g1), "tol": np.empty(g1),
            "J": np.empty((nx, nx))}
        a = lambda *names: [b[k].ctypes.data for k in names]
        self._ctx = lib.bo_new(nx, npar, nu, ng, M, *a("nominal", "lower", "herm"),
                               len(b["herm"]), rtol, atol, abstol, event_tol,
                               *a("x0", "p", "U", "u", "X", "G", "GD", "N", "err", "low",
                                  "xf", "xfine", "perr", "g", "gd", "noise", "tol", "J"))
        if not self._ctx:
            raise MemoryError("bo_new: out of memory")
        self._stop = ctypes.c_int(0)
        self._stop_ptr = ctypes.addressof(self._stop)

    def __del__(self):
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx:
            try:
                self._lib.bo_free(ctx)
            except Exception:       # (at interpreter exit ctypes may be torn down first)
                pass

    def __call__(self, x0, p, t0: float, U, M: int, dt: float, nsub: int,
                 stride: int | None = None):
        """Up to M intervals of dt from (t0, x0 scaled), U (M + 1, nu) the inputs at the
        points: ({xf (nx, n), g, gdot, n (ng, n + 1), err, low (1, ...)}: the chunk_scan
        outputs of the n intervals computed, copies), stop (1: a candidate crossing in the
        last interval, 2: a non-finite state there, 3: its error sample above 1, 0: none
        of these, n = M). `stride`: every how many intervals an error sample (default:
        the run's err_stride)."""
        if M > self.M:
            raise ValueError(f"bo_scan: {M} intervals; the buffers hold {self.M}")
        b, ng = self._b, self._ng
        stride = stride or self._stride
        b["x0"][:], b["p"][:], b["U"][: M + 1] = x0, p, U
        n = self._lib.bo_scan(self._ctx, t0, M, dt, nsub, stride, self._stop_ptr)
        out = {"xf": b["X"][:n].T.copy(), "g": b["G"][: n + 1, :ng].T.copy(),
               "gdot": b["GD"][: n + 1, :ng].T.copy(), "n": b["N"][: n + 1, :ng].T.copy(),
               "err": b["err"][None, : -(-n // stride)].copy(),
               "low": b["low"][None, :n].copy()}
        return out, self._stop.value

    def piece(self, x0, p, t0: float, h: float, u, nsub: int, check: bool) -> dict:
        """One piece of h from (t0, x0 scaled) with u held: {xf, xfine, err (1, 1), g,
        gdot, n} as `_RK4Fns.piece` gives them (xfine and err with `check`) and tol, the
        guards' tolerances (`_Run.gtol`); copies."""
        b, ng = self._b, self._ng
        b["x0"][:], b["p"][:], b["u"][:] = x0, p, u
        self._lib.bo_piece(self._ctx, t0, h, nsub, int(check))
        out = {"xf": b["xf"].copy(), "g": b["g"][:ng].copy(), "gdot": b["gd"][:ng].copy(),
               "n": b["noise"][:ng].copy(), "tol": b["tol"][:ng].copy()}
        if check:
            out.update(xfine=b["xfine"].copy(), err=b["perr"].copy())
        return out

    def guards(self, t: float, x, p, u):
        """The guards, their time derivatives and tolerances (`_Run.gtol`) at (t, x
        unscaled): the event loop's `guards`; copies."""
        b, ng = self._b, self._ng
        b["x0"][:], b["p"][:], b["u"][:] = x, p, u
        self._lib.bo_guard_values(self._ctx, t)
        return b["g"][:ng].copy(), b["gd"][:ng].copy(), b["tol"][:ng].copy()

    def jacobian(self, t: float, x, p, u) -> np.ndarray:
        """The Jacobian of the right-hand side at (t, x unscaled) (the library's bo_jac,
        the entry check's); a copy."""
        b = self._b
        b["x0"][:], b["p"][:], b["u"][:] = x, p, u
        self._lib.bo_jacobian(self._ctx, t)
        return b["J"].T.copy()          # (column-major in C)

    def candidate(self, a: float, da: float, b: float, db: float, h: float,
                  tol: float) -> bool:
        """The chunk's candidate test of one guard over one interval (for the tests)."""
        herm = self._b["herm"]
        return bool(self._lib.bo_candidate(a, da, b, db, h, tol, herm.ctypes.data, len(herm)))


# ---- compilation -----------------------------------------------------------------------------
def cache_dir() -> Path:
    env = os.environ.get("BARREL_OCP_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "barrel-ocp"


def find_compiler() -> str | None:
    """The C compiler: $CC if set (None if it does not exist), else gcc, else cc."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def compile_functions(funcs: list, tag: str, stats: dict, flags=None, extra: str = ""):
    """The Functions `funcs` (SX, dense) compiled into one shared library and loaded with
    casadi.external (same names, inputs and outputs), with the library's path: (list,
    Path); or None without a compiler (or when compiling fails; one line on stderr).
    `extra`: C source compiled after the generated one (it may call the functions by
    name). `stats` accumulates compile_s, libraries_compiled, libraries_reused and the
    compiler. `flags`: the compiler flags (default CFLAGS, -O0 for a source above
    LARGE_SOURCE)."""
    t0 = time.perf_counter()
    cc = find_compiler()
    stats["compiler"] = cc
    if cc is None:
        _say_once("barrel-ocp: no C compiler found (gcc, cc or $CC): the rk4 integrator runs "
                  "interpreted (about 4-6x slower); install gcc to compile it")
        return None
    src = c_source(funcs, tag) + extra
    if flags is None:
        flags = CFLAGS if len(src) <= LARGE_SOURCE else ("-O0", *CFLAGS[1:])
        stats["cflags"] = " ".join(flags)
    key = hashlib.sha256("\0".join([src, cc, " ".join(flags), ca.__version__]).encode())
    d = cache_dir()
    so = d / f"{tag}_{key.hexdigest()[:24]}.so"
    if so.exists():
        stats["libraries_reused"] = stats.get("libraries_reused", 0) + 1
    else:
        try:
            d.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                c = Path(tmp) / f"{tag}.c"
                c.write_text(src)
                build_shared(cc, [c], so, flags)
        except OSError as e:
            _say_once(f"barrel-ocp: compiling with {cc} failed ({e}): the rk4 integrator runs "
                      "interpreted")
            return None
        stats["libraries_compiled"] = stats.get("libraries_compiled", 0) + 1
    out = [ca.external(F.name(), str(so)) for F in funcs]
    stats["compile_s"] = stats.get("compile_s", 0.0) + time.perf_counter() - t0
    return out, so


def c_source(funcs: list, name: str) -> str:
    """The C source of the Functions `funcs` (CasADi's CodeGenerator, no header)."""
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for F in funcs:
        cg.add(F)
    return cg.dump()


def build_shared(cc: str, sources: list, out: Path, flags=CFLAGS, include=()):
    """Compile C `sources` into the shared library `out` (written whole: built beside it
    under a temporary name, then renamed). OSError with the compiler's last line on failure."""
    out = Path(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [cc, *flags, *[f"-I{i}" for i in include], *map(str, sources), "-o", str(tmp), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise OSError((r.stderr.strip().splitlines() or ["failed"])[-1][:200])
    os.replace(tmp, out)
