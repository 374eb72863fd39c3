"""A CasADi path-tracking MPC on the one truck model: converged by FATROP (default) or IPOPT,
or one real-time iteration per control step (``rti``).

State ``[x, y, yaw, v, δ]`` (front-axle pose, wheel-speed and swivel set-points),
control ``[acceleration, swivel rate]``; the dynamics are ``state_derivative`` from
``forkctl.kinematics`` — the function the simulator uses — discretized by RK4 over the
control period. Multiple shooting with the variables interleaved ``x0, u0, x1, …, xN``
and, per stage, the gap-closing constraint ``x_{k+1} − F(x_k, u_k) = 0`` followed by the
stage's path constraints: the layout FATROP's structure detection turns into its
Riccati recursion.

Cost (one stage, against a reference ``[x_r, y_r, ψ_r, v_r]`` from ``ReferencePath``)::

    ℓ = q_lon·e_lon² + q_lat·e_lat² + q_ψ·2(1 − cos(ψ − ψ_r)) + q_v·(v − v_r)² + r_a·a² + r_ω·ω²

with the position error split along and across the reference heading; the terminal
stage carries ``terminal`` times the state terms. A solve never raises: it returns an
``MPCSolution`` whose ``status`` says what happened.

The real-time iteration (``MPCConfig(solver="rti")``, Diehl's RTI as in acados and
ACADO) takes one Gauss-Newton SQP step per control step from the previous solution
shifted by one stage. The cost above is a sum of squares (``2(1 − cos d) = (2 sin(d/2))²``),
so the Gauss-Newton Hessian is the exact cost's curvature and the iteration has the
converged solve's fixed point. The states are condensed out (the QP's variables are the
controls, 30 with the default horizon; the stages' speed and swivel bounds become as many
rows) by generated, compiled code;
qpOASES solves the dense QP, warm-started from the previous multipliers; the whole step
(linearization, condensing, QP, expansion) is one CasADi function called through its
buffer interface, without a Python object per call.
"""

from __future__ import annotations

import contextlib
import enum
import fcntl
import hashlib
import math
import os
import sys
import threading
import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from forkctl.files import atomic_write, replacing, sha256
from forkctl.kinematics.integration import midpoint, rk4
from forkctl.kinematics.model import state_derivative
from forkctl.kinematics.params import ForkliftParams
from forkctl.types import CONTROL_PERIOD

N_STATE, N_CONTROL, N_REF = 5, 2, 4
SOLVERS = ("fatrop", "ipopt", "rti")


class SolveStatus(enum.Enum):
    """How a solve ended. Only ``SOLVED`` solutions are used to drive."""

    SOLVED = "solved"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    FAILED = "failed"
    """The solver stopped for another reason (restoration failure, ill-posed data, error)."""
    NOT_FINITE = "not_finite"
    """NaN or infinity in the inputs (the solver is not called) or in the solution."""


@dataclass(frozen=True)
class TrackingWeights:
    """Cost weights of the tracking MPC (see the module docstring)."""

    longitudinal: float = 2.0
    lateral: float = 40.0
    heading: float = 15.0
    speed: float = 3.0
    acceleration: float = 0.5
    swivel_rate: float = 0.3
    terminal: float = 5.0

    def as_array(self) -> np.ndarray:
        return np.array(
            [
                self.longitudinal,
                self.lateral,
                self.heading,
                self.speed,
                self.acceleration,
                self.swivel_rate,
                self.terminal,
            ]
        )


@dataclass(frozen=True)
class MPCConfig:
    """Horizon, limits and solver of the tracking MPC.

    The limits sit a little inside the truck's (``ForkliftParams``) so that the plan
    stays feasible for the real actuators with their lag.
    """

    horizon: int = 15
    """Stages; with ``dt`` the preview is 1.5 s (the braking distance from cruise speed)."""
    dt: float = CONTROL_PERIOD
    """Stage length, s (the 10 Hz control period)."""
    integrator: str = "midpoint"
    """``rk4`` or ``midpoint`` discretization of the model over a stage."""
    solver: str = "fatrop"
    """``fatrop`` or ``ipopt`` (converged), or ``rti`` (one real-time iteration a step)."""
    max_iterations: int = 30
    tolerance: float = 1e-4
    mu_init: float = 1e-3
    """Initial barrier parameter: small, because every solve is warm-started."""
    rti_start_iterations: int = 10
    """``rti``: iterations of the first solve after a reset (no previous solution)."""
    jit: bool = True
    """Compile the NLP's functions to machine code (system C compiler) instead of CasADi's
    virtual machine: about twice as fast per solve. Compiled once per configuration and
    cached on disk (``FORKCTL_CACHE``, default ``~/.cache/forkctl``); without a compiler
    the solver falls back to the virtual machine with a warning."""
    acceleration_limit: float = 0.8
    swivel_rate_limit: float = math.radians(85.0)
    reverse_speed_limit: float = 0.6
    swivel_limit: float = math.radians(89.0)

    def __post_init__(self) -> None:
        if self.integrator not in ("rk4", "midpoint"):
            raise ValueError(
                f"MPCConfig.integrator must be 'rk4' or 'midpoint', got {self.integrator!r}"
            )
        if self.solver not in SOLVERS:
            raise ValueError(
                f"MPCConfig.solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}"
            )
        if self.horizon < 2 or self.dt <= 0:
            raise ValueError("MPCConfig: horizon must be at least 2 and dt positive")
        if self.rti_start_iterations < 1:
            raise ValueError("MPCConfig.rti_start_iterations must be at least 1")


@dataclass(frozen=True)
class MPCSolution:
    """The result of one solve.

    Attributes:
        status: how the solve ended.
        states: ``(N + 1, 5)`` planned ``[x, y, yaw, v, δ]``; the last good guess on failure.
        controls: ``(N, 2)`` planned ``[acceleration m/s², swivel rate rad/s]``.
        iterations: solver iterations.
        solve_time: wall time of the solver call, s.
        cost: objective value (``nan`` on failure).
        message: the solver's own word on failure.
    """

    status: SolveStatus
    states: np.ndarray = field(repr=False)
    controls: np.ndarray = field(repr=False)
    iterations: int
    solve_time: float
    cost: float = math.nan
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is SolveStatus.SOLVED


@dataclass(frozen=True)
class _Problem:
    solver: ca.Function
    lbg: ca.DM  # kept as DM: converting them from numpy every solve is a real share of it
    ubg: ca.DM
    n_variables: int
    # One solver object serves every MPC of the process (``_problem`` is cached), and a
    # CasADi Function's work memory is not safe to share: threads solve one at a time.
    lock: threading.Lock = field(default_factory=threading.Lock, compare=False)


def cache_dir() -> Path:
    """Where compiled solvers are kept: ``$FORKCTL_CACHE`` or ``~/.cache/forkctl``."""
    return Path(os.environ.get("FORKCTL_CACHE", Path.home() / ".cache" / "forkctl"))


def _cache_key(params: ForkliftParams, config: MPCConfig) -> str:
    """Changes with the configuration, the CasADi version and the code that defines the NLP."""
    import forkctl.kinematics.integration as integration
    import forkctl.kinematics.model as model

    digest = hashlib.sha256()
    for part in (repr(params), repr(config), ca.__version__):
        digest.update(part.encode())
    for module in (model, integration, sys.modules[__name__]):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()[:16]


@lru_cache(maxsize=8)
def _build(params: ForkliftParams, config: MPCConfig) -> _Problem | _RTIProblem:
    """The solver, once per process and configuration (compiled ones from disk)."""
    n_variables = _rti_layout(config)[0]  # the same interleaved variables for every solver
    if config.solver == "rti":
        name = "forkctl_mpc_rti"
        make = lambda jit: _rti_function(params, config, jit)  # noqa: E731

        def wrap(function: ca.Function) -> _RTIProblem:
            parts = (function.find_function(f"forkctl_rti_{p}") for p in ("condense", "expand"))
            return _RTIProblem(_rti_assemble(config, *parts), config)

    else:
        nlp, lbg, ubg, equality = _transcribe(params, config)
        lbg, ubg = ca.DM(lbg), ca.DM(ubg)
        options = _solver_options(config, equality)
        name = f"forkctl_mpc_{config.solver}"

        def make(jit: dict) -> ca.Function:
            if not jit:
                return ca.nlpsol(name, config.solver, nlp, options)
            extra = {**jit, "common_options": {"final_options": jit}}
            return ca.nlpsol(name, config.solver, nlp, {**options, **extra})

        wrap = lambda function: _Problem(function, lbg, ubg, n_variables)  # noqa: E731
    if not config.jit:
        with _quiet_stdout():
            return wrap(make({}))
    path = (cache_dir() / f"{name}-{_cache_key(params, config)}.casadi").resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    # CasADi writes its C sources and objects to the working directory, and a load unpacks
    # the embedded binaries (and leaves empty jit_tmp*.c files) there: compile and load
    # in a folder of the cache that stays (a ``directory`` JIT option would be serialized
    # too). The working directory is the process's, so threads build one at a time.
    scratch = path.with_suffix(".jit")
    with _BUILD_LOCK, open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one process compiles or unpacks, the others wait
        scratch.mkdir(exist_ok=True)
        with _working_directory(str(scratch)), _quiet_stdout():
            for attempt in range(2):
                if not _valid_solver_file(path):
                    solver = _compile(make, path)
                    if solver is None:  # no compiler: the virtual machine still works
                        return wrap(make({}))
                try:
                    return wrap(ca.Function.load(str(path)))
                except RuntimeError as error:
                    if attempt:
                        raise
                    warnings.warn(
                        f"MPC: the compiled solver {path} does not load ({error}); "
                        "compiling it again",
                        stacklevel=3,
                    )
                    path.unlink(missing_ok=True)
    raise AssertionError("unreachable")


_BUILD_LOCK = threading.Lock()


def _compile(make, path: Path):
    """Compile the solver ``make(jit options)`` builds (in the working directory) and save it
    to ``path`` atomically, with its SHA-256 beside it; ``None`` (and a warning) without a
    working compiler."""
    jit = {
        "jit": True,
        "compiler": "shell",
        "jit_serialize": "embed",
        "jit_options": {"flags": ["-O1"], "verbose": False},
    }
    try:
        solver = make(jit)
    except RuntimeError as error:
        warnings.warn(f"MPC: JIT compilation failed ({error}); using CasADi's VM", stacklevel=4)
        return None
    with replacing(path) as partial:
        solver.save(str(partial))
        checksum = sha256(partial)
    atomic_write(path.with_suffix(".sha256"), checksum)
    return solver


def _valid_solver_file(path: Path) -> bool:
    """Whether ``path`` is a complete compiled solver: its SHA-256 matches the one written
    with it. A truncated or damaged file (which would crash the process on loading) is
    removed with a warning and compiled again."""
    if not path.exists():
        return False
    digest = path.with_suffix(".sha256")
    if digest.exists() and digest.read_text().strip() == sha256(path):
        return True
    why = "is incomplete or damaged" if digest.exists() else "has no checksum"
    warnings.warn(f"MPC: the compiled solver {path} {why}; compiling it again", stacklevel=4)
    path.unlink(missing_ok=True)
    return False


@contextlib.contextmanager
def _working_directory(path: str):
    """Run the block with ``path`` as the working directory."""
    previous = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(previous)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence the C libraries' own printing to standard output in the block (qpOASES prints
    its licence banner whenever a solver is made); Python's output is flushed first."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no standard output to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        _flush_c_stdio()  # what the C library printed goes to the null device, not later
        os.dup2(saved, 1)
        os.close(saved)


def _flush_c_stdio() -> None:
    """``fflush(NULL)``: write out the C library's buffered output now."""
    import ctypes
    import ctypes.util

    with contextlib.suppress(OSError, AttributeError, TypeError):
        ctypes.CDLL(ctypes.util.find_library("c") or None).fflush(None)


def _transcribe(params: ForkliftParams, config: MPCConfig):
    """The multiple-shooting NLP (see the module docstring) and its constraint bounds."""
    N, dt = config.horizon, config.dt
    x_sym, u_sym = ca.SX.sym("x", N_STATE), ca.SX.sym("u", N_CONTROL)
    step = ca.Function(
        "F",
        [x_sym, u_sym],
        [
            (rk4 if config.integrator == "rk4" else midpoint)(
                lambda s, u: state_derivative(s, u, params.wheelbase), x_sym, u_sym, dt
            )
        ],
    )
    X = [ca.SX.sym(f"x{k}", N_STATE) for k in range(N + 1)]
    U = [ca.SX.sym(f"u{k}", N_CONTROL) for k in range(N)]
    x_init = ca.SX.sym("x_init", N_STATE)
    ref = ca.SX.sym("ref", N_REF, N + 1)
    w = ca.SX.sym("w", 7)

    def state_cost(x, r):
        c, s = ca.cos(r[2]), ca.sin(r[2])
        ex, ey = x[0] - r[0], x[1] - r[1]
        e_lon, e_lat = c * ex + s * ey, -s * ex + c * ey
        return (
            w[0] * e_lon**2
            + w[1] * e_lat**2
            + w[2] * 2 * (1 - ca.cos(x[2] - r[2]))
            + w[3] * (x[3] - r[3]) ** 2
        )

    u_low = [-config.acceleration_limit, -config.swivel_rate_limit]
    u_high = [config.acceleration_limit, config.swivel_rate_limit]
    x_low = [-config.reverse_speed_limit, -config.swivel_limit]
    x_high = [params.max_speed, config.swivel_limit]
    cost, g, lbg, ubg, equality = 0, [], [], [], []

    def add(expr, low, high, is_equality):
        g.append(expr)
        lbg.extend(low)
        ubg.extend(high)
        equality.extend([is_equality] * len(low))

    for k in range(N):
        cost += state_cost(X[k], ref[:, k]) + w[4] * U[k][0] ** 2 + w[5] * U[k][1] ** 2
        add(X[k + 1] - step(X[k], U[k]), [0.0] * N_STATE, [0.0] * N_STATE, True)
        if k == 0:
            add(X[0] - x_init, [0.0] * N_STATE, [0.0] * N_STATE, True)
        add(U[k], u_low, u_high, False)
        if k > 0:
            add(X[k][3:5], x_low, x_high, False)
    add(X[N][3:5], x_low, x_high, False)
    cost += w[6] * state_cost(X[N], ref[:, N])

    variables = []
    for k in range(N):
        variables += [X[k], U[k]]
    variables.append(X[N])
    nlp = {
        "x": ca.vertcat(*variables),
        "f": cost,
        "g": ca.vertcat(*g),
        "p": ca.vertcat(x_init, ca.vec(ref), w),
    }
    return nlp, np.array(lbg), np.array(ubg), equality


def _state_residuals(x, r, w):
    """The state terms of the stage cost as residuals: their squares sum to
    ``_transcribe``'s ``state_cost`` (``2(1 − cos d) = (2 sin(d/2))²``)."""
    c, s = ca.cos(r[2]), ca.sin(r[2])
    ex, ey = x[0] - r[0], x[1] - r[1]
    return ca.vertcat(
        ca.sqrt(w[0]) * (c * ex + s * ey),
        ca.sqrt(w[1]) * (-s * ex + c * ey),
        ca.sqrt(w[2]) * 2 * ca.sin((x[2] - r[2]) / 2),
        ca.sqrt(w[3]) * (x[3] - r[3]),
    )


def _rti_layout(config: MPCConfig) -> tuple[int, int, int]:
    """Sizes of the RTI function's packed input ``[w̄, p, λ]``: variables (interleaved
    ``x0, u0, …, xN``, as every solver here has them), parameters and QP multipliers
    (controls' bounds, then the stages' speed and swivel rows)."""
    N = config.horizon
    n_variables = N_STATE * (N + 1) + N_CONTROL * N
    return n_variables, N_STATE + N_REF * (N + 1) + 7, N_CONTROL * N + 2 * N


def _rti_function(params: ForkliftParams, config: MPCConfig, jit: dict) -> ca.Function:
    """One real-time iteration as one function: ``[w̄, p, λ] → [w, λ, cost, violation]``.

    Linearizes the dynamics and the residuals at ``w̄`` (the previous solution, shifted),
    condenses the states out (``Δx_k = G_k Δu + h_k`` with ``Δx_0 = x_init − x̄_0``, so
    the initial-state gap closes in one step), solves the Gauss-Newton QP in the
    controls with qpOASES from the multipliers ``λ``, and expands the step. ``cost`` is
    the objective at the new iterate; ``violation`` the largest bound violation of the
    QP's answer (a failed QP shows there). The linearization, condensing and expansion
    are compiled (``jit``) when given."""
    N, dt, NX, NU = config.horizon, config.dt, N_STATE, N_CONTROL
    n_variables, n_parameters, n_multipliers = _rti_layout(config)
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    integrate = rk4 if config.integrator == "rk4" else midpoint
    moved = integrate(lambda s, a: state_derivative(s, a, params.wheelbase), x, u, dt)
    step = ca.Function("F", [x, u], [moved, ca.jacobian(moved, x), ca.jacobian(moved, u)])
    w_bar, p = ca.SX.sym("w", n_variables), ca.SX.sym("p", n_parameters)
    x_init, ref, w = p[:NX], ca.reshape(p[NX : NX + N_REF * (N + 1)], N_REF, N + 1), p[-7:]
    X = [w_bar[k * (NX + NU) : k * (NX + NU) + NX] for k in range(N)] + [w_bar[N * (NX + NU) :]]
    U = [w_bar[k * (NX + NU) + NX : (k + 1) * (NX + NU)] for k in range(N)]
    G, h = [ca.SX.zeros(NX, NU * N)], [x_init - X[0]]
    for k in range(N):
        moved_k, A_k, B_k = step(X[k], U[k])
        G_next = A_k @ G[k]
        G_next[:, k * NU : (k + 1) * NU] += B_k
        G.append(G_next)
        h.append(A_k @ h[k] + moved_k - X[k + 1])
    hessian, gradient = ca.SX.zeros(NU * N, NU * N), ca.SX.zeros(NU * N, 1)
    for k in range(N + 1):
        scale = 1 if k < N else ca.sqrt(w[6])
        residual = scale * _state_residuals(X[k], ref[:, k], w)
        J_x = ca.jacobian(residual, X[k])
        J = J_x @ G[k]
        hessian += J.T @ J
        gradient += J.T @ (residual + J_x @ h[k])
    for k in range(N):
        for j in range(NU):
            i = k * NU + j
            hessian[i, i] += w[4 + j]
            gradient[i] += w[4 + j] * U[k][j]
    rows, low, high = [], [], []
    x_low = ca.DM([-config.reverse_speed_limit, -config.swivel_limit])
    x_high = ca.DM([params.max_speed, config.swivel_limit])
    rates = ca.DM([config.acceleration_limit, config.swivel_rate_limit])
    for k in range(1, N + 1):
        rows.append(G[k][3:5, :])
        base = X[k][3:5] + h[k][3:5]
        # Speed and swivel integrate their controls: from x_init they reach at most
        # k·dt·limit in k stages, so a bound out of that reach (a truck already faster
        # than allowed) is widened to it. The QP is then always feasible, and the expert
        # brakes as hard as allowed instead of failing.
        reach = k * dt * rates
        low.append(ca.fmin(x_low, x_init[3:5] + reach) - base)
        high.append(ca.fmax(x_high, x_init[3:5] - reach) - base)
    controls = ca.vertcat(*U)
    u_high = ca.repmat(rates, N)
    u_low = -u_high
    condense = ca.Function(
        "forkctl_rti_condense",
        [w_bar, p],
        [
            ca.densify(hessian),
            gradient,
            ca.densify(ca.vertcat(*rows)),
            ca.vertcat(*low),
            ca.vertcat(*high),
            u_low - controls,
            u_high - controls,
        ],
        jit,
    )
    du = ca.SX.sym("du", NU * N)
    new = []
    for k in range(N):
        new += [X[k] + G[k] @ du + h[k], U[k] + du[k * NU : (k + 1) * NU]]
    new.append(X[N] + G[N] @ du + h[N])
    new = ca.vertcat(*new)
    cost = 0
    for k in range(N + 1):
        x_k = new[k * (NX + NU) : k * (NX + NU) + NX]
        cost += (1 if k < N else w[6]) * ca.sumsqr(_state_residuals(x_k, ref[:, k], w))
        if k < N:
            u_k = new[k * (NX + NU) + NX : (k + 1) * (NX + NU)]
            cost += w[4] * u_k[0] ** 2 + w[5] * u_k[1] ** 2
    expand = ca.Function("forkctl_rti_expand", [w_bar, p, du], [new, cost], jit)
    return _rti_assemble(config, condense, expand)


def _rti_assemble(config: MPCConfig, condense: ca.Function, expand: ca.Function) -> ca.Function:
    """``_rti_function`` around its two compiled parts, with a fresh qpOASES solver: a
    loaded function brings its compiled parts, not the QP solver's options (qpOASES would
    print every iteration), so the solver is made anew in every process."""
    N, NU = config.horizon, N_CONTROL
    n_variables, n_parameters, n_multipliers = _rti_layout(config)
    qp = ca.conic(
        "forkctl_rti_qp",
        "qpoases",
        {"h": ca.Sparsity.dense(NU * N, NU * N), "a": ca.Sparsity.dense(2 * N, NU * N)},
        {"printLevel": "none", "sparse": False, "error_on_fail": False},
    )
    packed = ca.MX.sym("z", n_variables + n_parameters + n_multipliers)
    w_in = packed[:n_variables]
    p_in = packed[n_variables : n_variables + n_parameters]
    lam_in = packed[n_variables + n_parameters :]
    H, g, A, a_low, a_high, du_low, du_high = condense(w_in, p_in)
    answer = qp(
        h=H, g=g, a=A, lba=a_low, uba=a_high, lbx=du_low, ubx=du_high,
        lam_x0=lam_in[: NU * N], lam_a0=lam_in[NU * N :],
    )  # fmt: skip
    du_out = answer["x"]
    rows_out = ca.mtimes(A, du_out)
    violation = ca.mmax(
        ca.vertcat(du_low - du_out, du_out - du_high, a_low - rows_out, rows_out - a_high)
    )
    new_w, new_cost = expand(w_in, p_in, du_out)
    out = ca.vertcat(new_w, answer["lam_x"], answer["lam_a"], new_cost, violation)
    return ca.Function("forkctl_mpc_rti", [packed], [out])


class _RTIProblem:
    """The RTI function and the buffer it is called through: the packed input and output
    are numpy arrays it reads and writes in place (no CasADi object per call). The buffer
    holds the QP solver's memory (qpOASES hot-starts from its last answer), so a failed
    solve ``renew``s it: a failure never poisons the solves after it."""

    def __init__(self, function: ca.Function, config: MPCConfig) -> None:
        self.function = function
        self.layout = _rti_layout(config)  # variables, parameters, multipliers
        self.n_variables = self.layout[0]
        self.packed_in = np.zeros(function.nnz_in(0))
        self.packed_out = np.zeros(function.nnz_out(0))
        self.lock = threading.Lock()  # one solver memory: threads solve one at a time
        self.renew()

    def renew(self) -> None:
        """A fresh buffer, and so a fresh QP solver memory, for the same arrays."""
        self.buffer, self.evaluate = self.function.buffer()
        self.buffer.set_arg(0, memoryview(self.packed_in))
        self.buffer.set_res(0, memoryview(self.packed_out))
        # qpOASES prints its banner on its first solve: one on a plain problem (at rest on
        # the reference, unit weights), silenced.
        kept = self.packed_in.copy()
        n_variables, n_parameters, _ = self.layout
        self.packed_in[:] = 0.0
        self.packed_in[n_variables + n_parameters - 7 : n_variables + n_parameters] = 1.0
        with _quiet_stdout(), contextlib.suppress(RuntimeError):
            self.evaluate()
        self.packed_in[:] = kept


def _solver_options(config: MPCConfig, equality: list[bool]) -> dict:
    options: dict = {"expand": True, "print_time": False}
    if config.solver == "fatrop":
        options.update(
            {
                "structure_detection": "auto",
                "equality": equality,
                "fatrop": {
                    "print_level": 0,
                    "max_iter": config.max_iterations,
                    "tol": config.tolerance,
                    "mu_init": config.mu_init,
                    "bound_push": 1e-7,
                    "bound_frac": 1e-7,
                },
            }
        )
    else:
        options["ipopt"] = {
            "print_level": 0,
            "sb": "yes",
            "max_iter": config.max_iterations,
            "tol": config.tolerance,
            "mu_init": config.mu_init,
            "warm_start_init_point": "yes",
            "warm_start_bound_push": 1e-7,
            "warm_start_mult_bound_push": 1e-7,
        }
    return options


class PathTrackingMPC:
    """Tracks a reference ``(N + 1, 4)`` of ``[x, y, yaw, v]`` from a state ``[x, y, yaw, v, δ]``.

    Warm-starts every solve from the previous solution shifted by one stage.

    >>> mpc = PathTrackingMPC()
    >>> reference = np.array([[0.0, -0.1 * k, -math.pi / 2, 1.0] for k in range(16)])
    >>> solution = mpc.solve(np.array([0.0, 0.0, -math.pi / 2, 0.0, 0.0]), reference)
    >>> solution.status.value, bool(solution.controls[0, 0] > 0)
    ('solved', True)
    """

    def __init__(
        self,
        params: ForkliftParams = ForkliftParams(),
        config: MPCConfig = MPCConfig(),
        weights: TrackingWeights = TrackingWeights(),
    ) -> None:
        self.params, self.config, self.weights = params, config, weights
        self._problem = _build(params, config)
        self._stride = N_STATE + N_CONTROL
        stages = self._stride * np.arange(config.horizon + 1)[:, None]
        self._state_index = stages + np.arange(N_STATE)  # (N + 1, 5) into the variables
        self._control_index = stages[:-1] + N_STATE + np.arange(N_CONTROL)  # (N, 2)
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._guess: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._multipliers: np.ndarray | None = None  # the RTI's QP multipliers

    def _initial_guess(self, state: np.ndarray, reference: np.ndarray) -> np.ndarray:
        if self._guess is not None:
            return self._guess
        guess = np.zeros(self._problem.n_variables)
        for k in range(self.config.horizon + 1):  # the reference itself, at the current set-points
            guess[k * self._stride : k * self._stride + N_STATE] = [
                *reference[k, :3],
                state[3],
                state[4],
            ]
        return guess

    def solve(
        self,
        state: np.ndarray,
        reference: np.ndarray,
        weights: TrackingWeights | None = None,
    ) -> MPCSolution:
        """Plan from ``state`` along ``reference``; never raises."""
        weights = weights or self.weights
        weights_array = weights.as_array()
        if not math.isfinite(float(state.sum()) + float(reference.sum()) + weights_array.sum()):
            empty = self._unpack(np.zeros(self._problem.n_variables))
            return MPCSolution(SolveStatus.NOT_FINITE, *empty, 0, 0.0, message="non-finite input")
        guess = self._initial_guess(state, reference)
        parameters = np.concatenate([state, reference.T.ravel(order="F"), weights_array])
        if self.config.solver == "rti":
            return self._iterate(guess, parameters)
        arguments = {
            "x0": guess,
            "p": parameters,
            "lbg": self._problem.lbg,
            "ubg": self._problem.ubg,
        }
        if self.config.solver == "ipopt" and self._lam_g is not None:
            arguments.update(lam_x0=self._lam_x, lam_g0=self._lam_g)
        start = time.perf_counter()
        try:
            with self._problem.lock:
                result = self._problem.solver(**arguments)
                stats = self._problem.solver.stats()
        except RuntimeError as error:  # ill-posed data, evaluation errors
            self.reset()
            return MPCSolution(
                SolveStatus.FAILED,
                *self._unpack(guess),
                0,
                time.perf_counter() - start,
                message=str(error).splitlines()[-1],
            )
        elapsed = time.perf_counter() - start
        solution = np.asarray(result["x"]).ravel()
        status = _status(stats)
        cost = float(result["f"])
        if not (np.all(np.isfinite(solution)) and math.isfinite(cost)):
            status = SolveStatus.NOT_FINITE
        iterations = int(stats.get("iter_count", -1))
        message = "" if status is SolveStatus.SOLVED else str(stats.get("return_status", ""))
        shown = solution if status is not SolveStatus.NOT_FINITE else guess
        answer = self._finish(status, solution, shown, iterations, elapsed, cost, message)
        if answer.ok and self.config.solver == "ipopt":  # FATROP cannot warm-start from them
            self._lam_x = np.asarray(result["lam_x"]).ravel()
            self._lam_g = np.asarray(result["lam_g"]).ravel()
        return answer

    def _iterate(self, guess: np.ndarray, parameters: np.ndarray) -> MPCSolution:
        """The real-time iteration: one step from the shifted previous solution (or
        ``rti_start_iterations`` from the reference after a reset)."""
        problem = self._problem
        n, n_parameters, n_multipliers = problem.layout
        iterations = 1 if self._multipliers is not None else self.config.rti_start_iterations
        start = time.perf_counter()
        with problem.lock:
            packed, out = problem.packed_in, problem.packed_out
            packed[:n] = guess
            packed[n : n + n_parameters] = parameters
            packed[n + n_parameters :] = 0.0 if self._multipliers is None else self._multipliers
            failure = ""
            try:
                for _ in range(iterations):
                    out[-1] = math.nan  # a failed evaluation writes no output: this stays
                    problem.evaluate()
                    if math.isnan(out[-1]):  # (also a NaN bound violation)
                        failure = "the QP solver failed (infeasible or ill-posed)"
                        break
                    packed[:n] = out[:n]
                    packed[n + n_parameters :] = out[n : n + n_multipliers]
            except RuntimeError as error:  # ill-posed data, evaluation errors
                failure = str(error).splitlines()[-1]
            solution, multipliers = out[:n].copy(), out[n : n + n_multipliers].copy()
            cost, violation = float(out[-2]), float(out[-1])
            if failure or not math.isfinite(float(out.sum())):
                problem.renew()  # its hot start would begin from this failure
        elapsed = time.perf_counter() - start
        status = SolveStatus.SOLVED
        if failure or violation > 1e-6:
            failure = failure or f"the QP's answer violates its bounds by {violation:.2g}"
            status = SolveStatus.FAILED
        if not math.isfinite(float(solution.sum()) + cost):
            status, failure = SolveStatus.NOT_FINITE, "non-finite iterate"
        shown = solution if status is SolveStatus.SOLVED else guess
        answer = self._finish(status, solution, shown, iterations, elapsed, cost, failure)
        if answer.ok:
            self._multipliers = multipliers
        return answer

    def _finish(
        self,
        status: SolveStatus,
        solution: np.ndarray,
        shown: np.ndarray,
        iterations: int,
        elapsed: float,
        cost: float,
        message: str,
    ) -> MPCSolution:
        """The ``MPCSolution`` showing ``shown``; a solved ``solution``, shifted by one
        stage (drop ``(x0, u0)``, repeat the last control), is the next call's warm start,
        and any other status forgets the warm start."""
        if status is SolveStatus.SOLVED:
            self._guess = np.concatenate(
                [solution[self._stride :], solution[-N_STATE - N_CONTROL :]]
            )
        else:
            self.reset()
        states, controls = self._unpack(shown)
        solved = status is SolveStatus.SOLVED
        return MPCSolution(
            status, states, controls, iterations, elapsed, cost if solved else math.nan, message
        )

    def _unpack(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(N + 1, 5)`` states and ``(N, 2)`` controls of the interleaved variables."""
        return flat[self._state_index], flat[self._control_index]


def _status(stats: dict) -> SolveStatus:
    if stats.get("success"):
        return SolveStatus.SOLVED
    code = stats.get("return_status")
    if (
        code in ("Maximum_Iterations_Exceeded", 1)
        or stats.get("unified_return_status") == "SOLVER_RET_LIMITED"
    ):
        return SolveStatus.MAX_ITERATIONS
    if code in ("Infeasible_Problem_Detected", "Restoration_Failed"):
        return SolveStatus.INFEASIBLE
    return SolveStatus.FAILED
