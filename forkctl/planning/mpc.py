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
rows) by generated, compiled code; DAQP (or qpOASES) solves the dense QP; the compiled
expansion takes its step. The three are chained through CasADi's buffer interface: each
writes numpy arrays the next one reads, without a Python object per call.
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
RTI_QP_SOLVERS = ("daqp", "qpoases")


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
    rti_qp: str = "daqp"
    """``rti``: the dense QP solver, ``daqp`` (a dual active-set method made for MPC) or
    ``qpoases`` (online active set, hot-started); both ship with CasADi."""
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
        if self.rti_qp not in RTI_QP_SOLVERS:
            raise ValueError(
                f"MPCConfig.rti_qp must be one of {', '.join(RTI_QP_SOLVERS)}, got {self.rti_qp!r}"
            )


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
            return _RTIProblem(*parts, config)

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


def _rti_layout(config: MPCConfig) -> tuple[int, int]:
    """Sizes of the RTI's inputs: variables (interleaved ``x0, u0, …, xN``, as every solver
    here has them) and parameters (initial state, reference, weights)."""
    N = config.horizon
    return N_STATE * (N + 1) + N_CONTROL * N, N_STATE + N_REF * (N + 1) + 7


def _rti_function(params: ForkliftParams, config: MPCConfig, jit: dict) -> ca.Function:
    """The real-time iteration's two compiled halves around its QP, in one function to
    save: ``forkctl_rti_condense`` ``[w̄, p] → [H, g, A, lba, uba, lbx, ubx]`` and
    ``forkctl_rti_expand`` ``[w̄, p, Δu, A, lba, uba, lbx, ubx] → [w, cost, violation]``.

    The condensing linearizes the dynamics and the residuals at ``w̄`` (the previous
    solution, shifted) and condenses the states out (``Δx_k = G_k Δu + h_k`` with
    ``Δx_0 = x_init − x̄_0``, so the initial-state gap closes in one step): the
    Gauss-Newton QP in the controls, ``min ½ΔuᵀHΔu + gᵀΔu`` with ``lbx ≤ Δu ≤ ubx`` and
    ``lba ≤ AΔu ≤ uba`` (the stages' speed and swivel). The expansion takes the QP's
    step to the new iterate, its cost, and the QP answer's largest bound violation (a
    failed QP shows there)."""
    N, dt, NX, NU = config.horizon, config.dt, N_STATE, N_CONTROL
    n_variables, n_parameters = _rti_layout(config)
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
    qp_data = [
        ca.densify(hessian),
        gradient,
        ca.densify(ca.vertcat(*rows)),
        ca.vertcat(*low),
        ca.vertcat(*high),
        -u_high - controls,
        u_high - controls,
    ]
    condense = ca.Function("forkctl_rti_condense", [w_bar, p], qp_data, jit)
    du = ca.SX.sym("du", NU * N)
    a = ca.SX.sym("a", 2 * N, NU * N)
    bounds = [ca.SX.sym(name, n) for name, n in (("lba", 2 * N), ("uba", 2 * N))]
    bounds += [ca.SX.sym(name, NU * N) for name in ("lbx", "ubx")]
    a_low, a_high, du_low, du_high = bounds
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
    rows_du = a @ du
    violation = ca.mmax(ca.vertcat(du_low - du, du - du_high, a_low - rows_du, rows_du - a_high))
    expand = ca.Function(
        "forkctl_rti_expand", [w_bar, p, du, a, *bounds], [new, cost, violation], jit
    )
    # Saved together (``find_function`` takes them apart): one file per configuration.
    w_in, p_in, du_in = (
        ca.MX.sym("w", n_variables),
        ca.MX.sym("p", n_parameters),
        ca.MX.sym("du", NU * N),
    )
    data = condense(w_in, p_in)
    return ca.Function(
        "forkctl_mpc_rti", [w_in, p_in, du_in], [*data, *expand(w_in, p_in, du_in, *data[2:])]
    )


class _RTIProblem:
    """One real-time iteration as three compiled calls chained through their buffers:
    the condensing writes the QP's data into the arrays the QP solver (``rti_qp``) reads,
    whose step the expansion reads in turn: numpy arrays read and written in place, no
    CasADi object and no graph between them per call. ``guess`` and ``parameters`` are
    the inputs; ``new``, ``cost`` and ``violation`` the outputs. The QP's buffer holds
    the solver's memory (qpOASES hot-starts from its last answer), so a failed solve
    ``renew``s it: a failure never poisons the solves after it."""

    def __init__(self, condense: ca.Function, expand: ca.Function, config: MPCConfig) -> None:
        N, NU = config.horizon, N_CONTROL
        self.n_variables, self.n_parameters = _rti_layout(config)
        self.guess, self.parameters = np.zeros(self.n_variables), np.zeros(self.n_parameters)
        self.data = [np.zeros(condense.nnz_out(i)) for i in range(condense.n_out())]
        self.new, self.cost, self.violation = np.zeros(self.n_variables), np.zeros(1), np.zeros(1)
        self.condense, self.expand = condense.buffer(), expand.buffer()
        _wire(self.condense[0], [self.guess, self.parameters], self.data)
        self.step = np.zeros(NU * N)
        _wire(
            self.expand[0],
            [self.guess, self.parameters, self.step, *self.data[2:]],
            [self.new, self.cost, self.violation],
        )
        options = {"error_on_fail": False}
        self._banner = config.rti_qp == "qpoases"  # its first solve prints one
        if self._banner:
            options.update(printLevel="none", sparse=False)
        sparsity = {"h": ca.Sparsity.dense(NU * N, NU * N), "a": ca.Sparsity.dense(2 * N, NU * N)}
        self.qp = ca.conic("forkctl_rti_qp", config.rti_qp, sparsity, options)
        names = dict(zip(("h", "g", "a", "lba", "uba", "lbx", "ubx"), self.data))
        self._qp_in = [names.get(n, np.zeros(self.qp.nnz_in(n))) for n in self.qp.name_in()]
        self._qp_out = [
            self.step if n == "x" else np.zeros(self.qp.nnz_out(n)) for n in self.qp.name_out()
        ]
        self.lock = threading.Lock()  # one solver memory: threads solve one at a time
        self.renew()

    def renew(self) -> None:
        """A fresh buffer, and so a fresh QP solver memory, for the same arrays."""
        self.solve_qp = self.qp.buffer()
        _wire(self.solve_qp[0], self._qp_in, self._qp_out)
        if not self._banner:
            return
        # qpOASES prints its banner on its first solve: one on a plain problem (at rest on
        # the reference, unit weights), silenced.
        kept = self.guess.copy(), self.parameters.copy()
        self.guess[:], self.parameters[:] = 0.0, 0.0
        self.parameters[-7:] = 1.0
        with _quiet_stdout(), contextlib.suppress(RuntimeError):
            self.evaluate()
        self.guess[:], self.parameters[:] = kept

    def evaluate(self) -> None:
        """One iteration from ``guess``: ``new``, its ``cost`` and the QP's ``violation``
        (NaN where the QP solver wrote no answer)."""
        self.condense[1]()
        self.step[:] = math.nan  # a QP solver that fails may write nothing
        self.solve_qp[1]()
        self.expand[1]()


def _wire(buffer, inputs: list[np.ndarray], outputs: list[np.ndarray]) -> None:
    """Point a function buffer's inputs and outputs at numpy arrays (kept alive by the caller)."""
    for i, array in enumerate(inputs):
        buffer.set_arg(i, memoryview(array))
    for i, array in enumerate(outputs):
        buffer.set_res(i, memoryview(array))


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
        self._weights = weights, weights.as_array()  # the last weights and their array
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._guess: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None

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
        if weights is not self._weights[0]:  # a style keeps its weights: one array each
            self._weights = weights, weights.as_array()
        parameters = np.concatenate([state, reference.ravel(), self._weights[1]])
        if not math.isfinite(float(parameters.sum())):
            empty = self._unpack(np.zeros(self._problem.n_variables))
            return MPCSolution(SolveStatus.NOT_FINITE, *empty, 0, 0.0, message="non-finite input")
        guess = self._initial_guess(state, reference)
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
        iterations = 1 if self._guess is not None else self.config.rti_start_iterations
        start = time.perf_counter()
        with problem.lock:
            problem.guess[:], problem.parameters[:] = guess, parameters
            failure = ""
            try:
                for iteration in range(iterations):
                    if iteration:  # from the last iterate
                        problem.guess[:] = problem.new
                    problem.evaluate()
                    violation = float(problem.violation[0])
                    if not violation <= 1e-6:  # (NaN: the QP solver wrote no answer)
                        failure = (
                            f"the QP's answer violates its bounds by {violation:.2g}"
                            if math.isfinite(violation)
                            else "the QP solver failed (infeasible or ill-posed)"
                        )
                        break
            except RuntimeError as error:  # ill-posed data, evaluation errors
                failure = str(error).splitlines()[-1]
            solution, cost = problem.new.copy(), float(problem.cost[0])
            finite = math.isfinite(float(solution.sum()) + cost)
            if failure or not finite:
                problem.renew()  # its hot start would begin from this failure
        elapsed = time.perf_counter() - start
        status = SolveStatus.FAILED if failure else SolveStatus.SOLVED
        if not finite and status is SolveStatus.SOLVED:
            status, failure = SolveStatus.NOT_FINITE, "non-finite iterate"
        shown = solution if status is SolveStatus.SOLVED else guess
        return self._finish(status, solution, shown, iterations, elapsed, cost, failure)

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
