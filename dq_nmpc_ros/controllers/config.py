"""Controller configuration: formulation, horizon, weights, constraints and solver options."""

import dataclasses

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.estimation.disturbance import DisturbanceConfig

CONTROLLER_TYPES = ('dq', 'baseline')
QP_SOLVERS = ('hpipm', 'daqp', 'qrqp', 'osqp')
HPIPM_INTERFACES = ('direct', 'casadi')
HPIPM_BUILDS = ('auto', 'x64-haswell', 'generic')
#: ControllerConfig fields that shape the built (and compiled) problem: fixed at run time.
REBUILD_FIELDS = ('controller_type', 'horizon_steps', 'horizon_s', 'integrator_substeps',
                  'qp_solver', 'hpipm_mode', 'hpipm_interface', 'hpipm_build',
                  'hpipm_riccati_first', 'hpipm_mu0', 'hpipm_tol_comp', 'hpipm_newton_mu0',
                  'hpipm_sqp_blocks', 'body_rate_slack_l1', 'body_rate_slack_l2',
                  'arena_slack_l1', 'arena_slack_l2', 'arena_backoff_m',
                  'qp_max_iter', 'sqp_qp_max_iter',
                  'qp_inf', 'unit_norm', 'unit_norm_band', 'bound_body_rates', 'compile',
                  'manifold_projection', 'sqp_hessian', 'large_error_hessian', 'pose_error_branch')
UNIT_NORM_MODES = ('soft', 'equality', 'inequality', 'none')
MANIFOLD_PROJECTIONS = ('normalize', 'none')
SQP_HESSIANS = ('gauss_newton', 'exact_cost', 'exact')
LARGE_ERROR_HESSIANS = ('auto', 'gauss_newton', 'exact_cost')
POSE_ERROR_BRANCHES = ('short_way', 'hysteresis')


#: Sun et al.'s R = 6 I on four rotor thrusts, mapped to (f, τ) through the paper vehicle's
#: plus-configuration mixer (arm 0.17 m, torque/thrust ratio 0.016 m):
#: R_(f,τ) = 6 diag(1/4, 1/(2 l²), 1/(2 l²), 1/(4 κ²)).
INPUT_WEIGHTS = (1.5, 104.0, 104.0, 5860.0)


def _require_positive_weights(name, values, size):
    require(len(values) == size, f'{name} needs {size} numbers, got {list(values)}')
    require_finite(name, *values)
    require(all(v > 0.0 for v in values),
            f'{name} must be positive definite (every diagonal entry > 0), got {list(values)}')


@dataclasses.dataclass(frozen=True)
class DqWeights(ConfigBase):
    """Diagonal weights of the DQ-NMPC cost (paper eq. 11-12).

    ``pose`` weighs ``Ln(q̂_d* ⊠ q̂) = (½φ, ½t)``: 3 rotation entries, then 3
    translation entries. ``twist`` weighs ``(ω_d - ω, v_b,d - v_b)``.
    ``input`` weighs ``(f_d - f, τ_d - τ)`` in 1/N² and 1/(N·m)².

    Tuning rule (one weight set, used in every experiment): the DQ cost has the
    same quadratic approximation at zero error as the baseline's. The baseline's
    attitude error ``vec(r_d* ⊗ r) ≈ ½φ`` equals the DQ rotation part, so the
    rotation weights are the baseline's (5, 5, 200); the DQ translation part is
    ``½t``, so its weights are 4x the baseline's position weights (200, 200, 500);
    twist and input weights are the baseline's. Both then settle from the same
    small errors alike (about 2 s from 2 m / 90° here), and any difference is the
    formulation's at large errors.
    """

    pose: tuple[float, ...] = (5.0, 5.0, 200.0, 800.0, 800.0, 2000.0)
    twist: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    input: tuple[float, ...] = INPUT_WEIGHTS
    terminal_pose: tuple[float, ...] = (5.0, 5.0, 200.0, 800.0, 800.0, 2000.0)
    terminal_twist: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)

    def validate(self):
        """Every weight is a positive diagonal of the right size."""
        for name, size in (('pose', 6), ('twist', 6), ('input', 4), ('terminal_pose', 6),
                           ('terminal_twist', 6)):
            _require_positive_weights(f'dq.{name}', getattr(self, name), size)


@dataclasses.dataclass(frozen=True)
class BaselineWeights(ConfigBase):
    """Diagonal weights of the baseline NMPC (Sun et al., T-RO 2022).

    ``attitude`` weighs the vector part of ``r_d* ⊗ r`` (short way). Sun et al.'s
    proportions: Q_pos = diag(200, 200, 500), Q_v = I, Q_q = diag(5, 5, 200), Q_ω = I;
    the input weight is their R = 6 I on rotor thrusts mapped to (f, τ)
    (:data:`INPUT_WEIGHTS`).
    """

    position: tuple[float, ...] = (200.0, 200.0, 500.0)
    velocity: tuple[float, ...] = (1.0, 1.0, 1.0)
    attitude: tuple[float, ...] = (5.0, 5.0, 200.0)
    rates: tuple[float, ...] = (1.0, 1.0, 1.0)
    input: tuple[float, ...] = INPUT_WEIGHTS
    terminal_position: tuple[float, ...] = (200.0, 200.0, 500.0)
    terminal_velocity: tuple[float, ...] = (1.0, 1.0, 1.0)
    terminal_attitude: tuple[float, ...] = (5.0, 5.0, 200.0)
    terminal_rates: tuple[float, ...] = (1.0, 1.0, 1.0)

    def validate(self):
        """Every weight is a positive diagonal of the right size."""
        for field in dataclasses.fields(self):
            size = 4 if field.name == 'input' else 3
            _require_positive_weights(f'baseline.{field.name}', getattr(self, field.name), size)


@dataclasses.dataclass(frozen=True)
class ControllerConfig(ConfigBase):
    """Everything the NMPC needs besides the vehicle, loaded from config/controller.yaml."""

    #: Formulation: 'dq' (DQ-NMPC) or 'baseline' (Sun et al.).
    controller_type: str = 'dq'
    #: Horizon: N shooting intervals over horizon_s seconds (RK4 on each).
    horizon_steps: int = 20
    horizon_s: float = 1.5
    #: RK4 substeps inside one shooting interval.
    integrator_substeps: int = 1
    #: QP back end: 'hpipm' (structured, default), 'daqp' (condensed), 'qrqp', 'osqp'.
    qp_solver: str = 'hpipm'
    #: HPIPM: mode ('speed_abs', 'speed', 'balance', 'robust'), iteration cap, and the value
    #: that replaces infinite bounds (HPIPM stalls with huge ones). 'speed_abs' is the fastest;
    #: the equality multipliers are always computed (comp_dual_sol_eq), so the KKT residuals
    #: are right in every mode. A failed QP is retried once in 'robust' mode.
    hpipm_mode: str = 'speed_abs'
    #: How HPIPM is called: 'direct' (a small C binding, compiled once, that keeps HPIPM's
    #: workspace between solves and boxes only bounded variables; falls back to 'casadi'
    #: when it cannot be built) or 'casadi' (CasADi's conic interface).
    hpipm_interface: str = 'direct'
    #: BLASFEO/HPIPM build of the direct binding: 'auto' (the Haswell build when the CPU has
    #: AVX2 and FMA and scripts/setup_venv.sh fetched it, else the CasADi wheel's generic
    #: one, with a log line saying why), 'x64-haswell' (same fallback) or 'generic'.
    hpipm_build: str = 'auto'
    #: Direct binding: try each QP's equality-constrained minimizer first (one Riccati
    #: recursion, x_0 pinned) and call HPIPM only when it is not the QP's solution (a reduced
    #: Hessian not positive definite, or an inequality it does not meet). When it is, it is
    #: the exact solution, with zero inequality multipliers, at about a third of HPIPM's cost.
    hpipm_riccati_first: bool = True
    #: HPIPM's initial barrier parameter and complementarity tolerance (its exit test in
    #: 'speed_abs'), for the modes other than the 'robust' retry and the full SQP's precise
    #: twin. Measured on the RTI QPs of the solve-time Lissajous (8 s, 100 Hz): HPIPM's
    #: defaults (10, 1e-8) take 3 iterations (max 4); with mu0 100, tol_comp 1e-6 takes 3
    #: for DQ-NMPC (unit_norm_weight 1000) and 2 for the baseline; 1e-5 takes 2 (max 3) for
    #: both, the step within 7e-6 (median) and 1.9e-4 (max) of a tightly solved QP, relative
    #: to its largest entry, and the same tracking RMSE to 1e-5 m.
    hpipm_mu0: float = 100.0
    hpipm_tol_comp: float = 1.0e-5
    #: sqp_hessian 'exact': HPIPM's initial barrier parameter for the Newton QPs (the
    #: Lagrangian's Hessian, tolerances of the full SQP's precise twin). 10 is HPIPM's own.
    #: sqp-iterations, 5 seeds x 20 poses: 1000 converges DQ-NMPC on 99/100 (10: 96/100),
    #: per-seed medians 20-21.5 iterations (10: 21-24), but its solves take about 13 % longer
    #: (more interior-point iterations per QP) and the baseline converges on 98/100 (10: 99).
    #: In regulation's first full SQP (600 poses, experiment's schedule) DQ-NMPC then
    #: converges on 599/600 trials (10: 600/600). So 1000 is an option, not the default.
    hpipm_newton_mu0: float = 10.0
    #: Direct binding: the full SQP's QPs (its precise and Newton twins) are partially
    #: condensed into this many stage blocks before HPIPM solves them (HPIPM's
    #: d_part_cond_qp, as acados' PARTIAL_CONDENSING_HPIPM; 0 or horizon_steps: none): the
    #: same QP in fewer, larger stages, which BLASFEO's kernels run faster. The RTI's QPs
    #: are not condensed (the Riccati-first solve takes nearly all of them), nor a full SQP's
    #: iterations once its KKT residuals are below qp.CONDENSED_KKT_FLOOR (1e-6: the
    #: condensed solutions are accurate to about 1e-8 only). Measured (AMD
    #: EPYC, N = 20, sqp-iterations' poses): a Newton QP's 10 interior-point iterations 492
    #: -> 386 µs; full-SQP solve time, seeds 0-2 (60 poses, configurations alternated pose by
    #: pose, best of 3), DQ-NMPC median 20.7 -> 18.3 ms (per-pose ratio 0.92), baseline 12.3
    #: -> 11.5 ms (0.93); seeds 0-9 (200 poses) converged DQ-NMPC 198/200 either way,
    #: baseline 198 -> 199/200. 4 or 5 blocks solve a QP faster still (322 µs at 4), but
    #: HPIPM then fails more Newton QPs (seed 0: MAX_ITER 4 -> 30), and the solves are slower.
    hpipm_sqp_blocks: int = 10
    #: HPIPM's iteration cap: qp_max_iter for the RTI's QPs (they take 2-4), sqp_qp_max_iter
    #: for the tight twins of every multi-iteration SQP (start-up, recovery, sqp_mode 'sqp',
    #: the experiments). sqp-iterations, seeds 0-4: at 50 DQ-NMPC's full SQP ended in
    #: qp_failed (MAX_ITER, in robust mode too) on 2 of 100 poses; at 100 both converge (96/100
    #: against 94/100; 200: the same), the baseline's 99/100 and both solve times unchanged.
    #: Seed 0's sqp-iterations and regulation (both schedules) are the same at 50 and 100.
    qp_max_iter: int = 50
    sqp_qp_max_iter: int = 100
    qp_inf: float = 1.0e4
    #: 'rti': one QP per control step (plus recovery_sqp_iterations at start-up and on
    #: large errors). 'sqp': a full SQP at every control step, with the line search, until
    #: every KKT residual is below sqp_tol or sqp_max_iter iterations ran.
    sqp_mode: str = 'rti'
    sqp_max_iter: int = 100
    sqp_tol: float = 1.0e-6
    #: QP Hessian: 'gauss_newton' (JᵀJ of the residual), 'exact_cost' (the cost's exact
    #: Hessian, the dynamics' second-order terms dropped, each stage block convexified) or
    #: 'exact' (full SQP only: the Lagrangian's exact Hessian, dynamics' second-order terms
    #: with the last QP's multipliers, solved by HPIPM's classical Riccati; a refused Newton
    #: step is retried regularized, then replaced by the Gauss-Newton step: controllers/sqp.py;
    #: RTI stays Gauss-Newton). The controller's own solves from large errors: below.
    sqp_hessian: str = 'gauss_newton'
    #: The Hessian of the controller's own solves from large pose errors, where it would be
    #: Gauss-Newton's: its recovery SQP iterations (start-up, errors above start_sqp_*) and
    #: RTI steps, from errors above exact_cost_position_m or exact_cost_angle_rad.
    #: 'exact_cost': the cost's exact Hessian, the dynamics' second-order terms dropped, each
    #: stage block convexified (the DQ-NMPC authors' acados set-up: EXTERNAL cost with
    #: GAUSS_NEWTON); 'gauss_newton': Gauss-Newton's everywhere. Below the thresholds RTI stays
    #: Gauss-Newton (the two nearly agree there, and the convexification, an
    #: eigendecomposition per stage, costs ~0.3 ms). 'auto': exact_cost for DQ-NMPC,
    #: gauss_newton for the baseline (a least-squares cost). Experiments' full SQPs
    #: (sqp_hessian) do not take it. Measured (regulation, 600 poses, worst settling, seeds 0 /
    #: 1, AMD EPYC): DQ-NMPC under the experiment's schedule 3.02 / 3.48 s Gauss-Newton,
    #: 2.66 / 2.36 s exact_cost (the baseline 2.72 / 2.78 s Gauss-Newton, 2.48 s exact_cost on
    #: seed 0); Gauss-Newton's model of the DQ pose error is poor at large errors, where the
    #: RTI then overshoots.
    large_error_hessian: str = 'auto'
    exact_cost_position_m: float = 1.0
    exact_cost_angle_rad: float = 1.0
    #: Full-SQP line search: 'merit' (Armijo on the l1 merit, second-order correction) or
    #: 'filter' (IPOPT's filter line search, second-order correction).
    sqp_globalization: str = 'filter'
    #: Full SQP: Levenberg-Marquardt damping added to the Gauss-Newton Hessian.
    sqp_levenberg_marquardt: float = 0.0
    #: Unit norm of the primary part (eq. 17): 'soft' (a least-squares penalty with weight
    #: unit_norm_weight, as the authors' code), 'equality', 'inequality' (|P|² within
    #: 1 ± unit_norm_band), 'none'. RK4 shrinks |P|² by ~1e-4 per node, so 'equality' is
    #: nearly infeasible (it forces ω ≈ 0) and is offered only for study; use 'soft'.
    unit_norm: str = 'soft'
    unit_norm_weight: float = 1000.0
    unit_norm_band: float = 1.0e-3
    #: 'normalize': the discrete dynamics return the state with its quaternion (DQ: the
    #: dual quaternion, primary part unit and P·D = 0) projected back onto the manifold,
    #: so every predicted node is on it by construction; 'none': plain RK4, |P| held by the
    #: unit_norm penalty. Measured on DQ-NMPC (regulation, 300 poses, controller's schedule):
    #: 'none' with unit_norm_weight 1000: 300/300, worst settling 2.70 s (experiment schedule:
    #: 300/300, 3.04 s); 'normalize': 297/300 (experiment: 299/300), 299/300 with weight 1000.
    #: Also tried (2026-12-16, 600 poses, experiment schedule, not kept): dynamics and cost
    #: evaluated at the projected node, 597/600 and worst settling 3.88 s, against 600/600 and
    #: 2.88 s for 'none'.
    manifold_projection: str = 'none'
    #: Bound the predicted body rates by the vehicle's body_rate_max_rad_s.
    bound_body_rates: bool = True
    #: Soft body-rate bounds (either > 0): a slack s per bound at stages 1..N, penalized by
    #: l1 |s| + l2 s² / 2 (as acados' idxsbx with zl/Zl), so a state whose rates the torque
    #: limits cannot bring inside the bounds in one stage still has a QP solution. Only the
    #: direct HPIPM binding (native soft constraints); CasADi's interface keeps them hard
    #: (logged). 0, 0: hard bounds.
    body_rate_slack_l1: float = 0.0
    body_rate_slack_l2: float = 0.0
    #: The arena's soft position constraints (NmpcController(..., arena=...); none without
    #: one): a slack s per wall side at nodes 1..N, penalized by arena_slack_l1 s +
    #: arena_slack_l2 s² / 2 (1/m, 1/m²: cost units). l1 above the constraints' largest
    #: multiplier makes the penalty exact (a prediction that can stay inside has zero slack);
    #: l1 must be > 0. Only the direct HPIPM binding: the other back ends refuse an arena
    #: (ValueError). Measured: docs/flight.md ("Arena").
    arena_slack_l1: float = 1.0e4
    arena_slack_l2: float = 1.0e2
    #: The OCP bounds the prediction this far (m) inside the arena's bounds (walls and
    #: ceiling less the margin), so that the error of the rows' linearization within one RTI
    #: step (DQ-NMPC's position is nonlinear in its state) leaves the prediction within them.
    #: In [0, 0.25].
    arena_backoff_m: float = 0.02
    #: DQ-NMPC's pose-error branch (controllers/dq_ocp.py): 'short_way' (the log of the
    #: shorter of q̂ and -q̂ at every linearization, the paper's) or 'hysteresis' (RTI steps:
    #: each node keeps its branch through π until the other is shorter by attitude_hysteresis,
    #: the margin on the error quaternion's scalar part: up to π + 2 asin(h), 0.02: 182.3°;
    #: a full SQP takes the short way at each of its iterates and leaves its branches as the
    #: history). Measured 2026-12-17 (regulation, 600 poses, converged and worst settling,
    #: seeds 0 / 1; baseline 600, 2.72 / 600, 2.78 s under the experiment's schedule, 600,
    #: 2.96 / 600, 2.80 s under the controller's): short_way 599 (trial 13 diverges: its
    #: branch flips at π between RTI steps), 3.16 / 600, 3.06 and 600, 2.74 / 600, 3.02;
    #: hysteresis 0.02 (this default) 600, 3.08 / 600, 3.48 and 600, 2.84 / 600, 2.68. With
    #: the history also kept inside full SQPs: 0.1: 600, 2.82 / 600, 3.48 and 600, 3.00 / 600,
    #: 3.12; 0.02: controller's 2.70 / 2.76, but sqp-iterations' DAQP pose 16 stalled. The RTI
    #: step pays ~20 µs for the choice (SqpSolver.oriented_references).
    pose_error_branch: str = 'hysteresis'
    attitude_hysteresis: float = 0.02
    #: Full SQP from the current guess whenever the position error exceeds this (m) or the
    #: attitude error exceeds start_sqp_angle_rad; RTI alone diverges from large errors.
    start_sqp_position_m: float = 1.0
    start_sqp_angle_rad: float = 1.0
    #: SQP iterations run at start-up and on a large error before RTI takes over.
    recovery_sqp_iterations: int = 10
    #: Consecutive solver failures before the safe hover/level command.
    max_consecutive_failures: int = 3
    #: Compile the linearization to C with the system compiler (cached on disk).
    compile: bool = True
    #: Weights of each formulation.
    dq: DqWeights = dataclasses.field(default_factory=DqWeights)
    baseline: BaselineWeights = dataclasses.field(default_factory=BaselineWeights)
    #: The external force/torque estimator whose estimate both OCPs predict with.
    disturbance: DisturbanceConfig = dataclasses.field(default_factory=DisturbanceConfig)

    def validate(self):
        """Raise ValueError for an invalid option, naming it."""
        require(self.controller_type in CONTROLLER_TYPES,
                f'controller_type must be one of {CONTROLLER_TYPES}, got {self.controller_type!r}')
        require(self.qp_solver in QP_SOLVERS,
                f'qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}')
        require(self.hpipm_interface in HPIPM_INTERFACES,
                f'hpipm_interface must be one of {HPIPM_INTERFACES}, got {self.hpipm_interface!r}')
        require(self.hpipm_build in HPIPM_BUILDS,
                f'hpipm_build must be one of {HPIPM_BUILDS}, got {self.hpipm_build!r}')
        require(self.hpipm_mode in ('speed_abs', 'speed', 'balance', 'robust'),
                f'hpipm_mode must be speed_abs, speed, balance or robust, got {self.hpipm_mode!r}')
        require(self.sqp_mode in ('rti', 'sqp'),
                f'sqp_mode must be rti or sqp, got {self.sqp_mode!r}')
        require(self.unit_norm in UNIT_NORM_MODES,
                f'unit_norm must be one of {UNIT_NORM_MODES}, got {self.unit_norm!r}')
        require(self.sqp_globalization in ('merit', 'filter'),
                f'sqp_globalization must be merit or filter, got {self.sqp_globalization!r}')
        require(self.sqp_hessian in SQP_HESSIANS,
                f'sqp_hessian must be one of {SQP_HESSIANS}, got {self.sqp_hessian!r}')
        require(self.large_error_hessian in LARGE_ERROR_HESSIANS,
                f'large_error_hessian must be one of {LARGE_ERROR_HESSIANS}, got '
                f'{self.large_error_hessian!r}')
        require_finite('exact_cost_position_m', self.exact_cost_position_m)
        require_finite('exact_cost_angle_rad', self.exact_cost_angle_rad)
        for name in ('exact_cost_position_m', 'exact_cost_angle_rad'):
            require(getattr(self, name) >= 0.0, f'{name} must be >= 0, got {getattr(self, name)}')
        require(self.manifold_projection in MANIFOLD_PROJECTIONS,
                f'manifold_projection must be one of {MANIFOLD_PROJECTIONS}, got '
                f'{self.manifold_projection!r}')
        require(2 <= self.horizon_steps <= 200,
                f'horizon_steps must be in [2, 200], got {self.horizon_steps}')
        require_finite('horizon_s', self.horizon_s)
        require(0.0 < self.horizon_s <= 10.0,
                f'horizon_s must be in (0, 10], got {self.horizon_s}')
        require(1 <= self.integrator_substeps <= 20,
                f'integrator_substeps must be in [1, 20], got {self.integrator_substeps}')
        require(1 <= self.qp_max_iter <= 1000,
                f'qp_max_iter must be in [1, 1000], got {self.qp_max_iter}')
        require(1 <= self.sqp_qp_max_iter <= 1000,
                f'sqp_qp_max_iter must be in [1, 1000], got {self.sqp_qp_max_iter}')
        require(self.hpipm_newton_mu0 > 0.0,
                f'hpipm_newton_mu0 must be positive, got {self.hpipm_newton_mu0}')
        require(0 <= self.hpipm_sqp_blocks <= self.horizon_steps,
                f'hpipm_sqp_blocks must be in [0, horizon_steps = {self.horizon_steps}], got '
                f'{self.hpipm_sqp_blocks}')
        require(self.hpipm_mu0 > 0.0 and self.hpipm_tol_comp > 0.0,
                f'hpipm_mu0 and hpipm_tol_comp must be positive, got {self.hpipm_mu0}, '
                f'{self.hpipm_tol_comp}')
        require_finite('body_rate_slack_l1', self.body_rate_slack_l1)
        require_finite('body_rate_slack_l2', self.body_rate_slack_l2)
        require(self.body_rate_slack_l1 >= 0.0 and self.body_rate_slack_l2 >= 0.0,
                f'body_rate_slack_l1 and body_rate_slack_l2 must be >= 0, got '
                f'{self.body_rate_slack_l1}, {self.body_rate_slack_l2}')
        require_finite('arena_slack_l1', self.arena_slack_l1)
        require_finite('arena_slack_l2', self.arena_slack_l2)
        require(self.arena_slack_l1 > 0.0,
                f'arena_slack_l1 must be > 0 (the exact penalty), got {self.arena_slack_l1}')
        require(self.arena_slack_l2 >= 0.0,
                f'arena_slack_l2 must be >= 0, got {self.arena_slack_l2}')
        require_finite('arena_backoff_m', self.arena_backoff_m)
        require(0.0 <= self.arena_backoff_m <= 0.25,
                f'arena_backoff_m must be in [0, 0.25] m, got {self.arena_backoff_m}')
        require(self.qp_inf >= 1.0, f'qp_inf must be >= 1, got {self.qp_inf}')
        require(1 <= self.sqp_max_iter <= 10000,
                f'sqp_max_iter must be in [1, 10000], got {self.sqp_max_iter}')
        require(self.sqp_tol > 0.0, f'sqp_tol must be positive, got {self.sqp_tol}')
        require(self.sqp_levenberg_marquardt >= 0.0,
                f'sqp_levenberg_marquardt must be >= 0, got {self.sqp_levenberg_marquardt}')
        require(self.unit_norm_weight >= 0.0,
                f'unit_norm_weight must be >= 0, got {self.unit_norm_weight}')
        require(0.0 < self.unit_norm_band < 0.5,
                f'unit_norm_band must be in (0, 0.5), got {self.unit_norm_band}')
        require(self.pose_error_branch in POSE_ERROR_BRANCHES,
                f'pose_error_branch must be one of {POSE_ERROR_BRANCHES}, got '
                f'{self.pose_error_branch!r}')
        require(0.0 <= self.attitude_hysteresis < 1.0,
                f'attitude_hysteresis must be in [0, 1), got {self.attitude_hysteresis}')
        require(self.start_sqp_position_m > 0.0 and self.start_sqp_angle_rad > 0.0,
                f'start_sqp thresholds must be positive, got {self.start_sqp_position_m}, '
                f'{self.start_sqp_angle_rad}')
        require(1 <= self.recovery_sqp_iterations <= 1000,
                f'recovery_sqp_iterations must be in [1, 1000], got '
                f'{self.recovery_sqp_iterations}')
        require(self.max_consecutive_failures >= 1,
                f'max_consecutive_failures must be >= 1, got {self.max_consecutive_failures}')

    @property
    def large_error_exact_cost(self):
        """Whether solves from large errors take the exact-cost Hessian (resolves 'auto')."""
        if self.large_error_hessian == 'auto':
            return self.controller_type == 'dq'
        return self.large_error_hessian == 'exact_cost'

    @property
    def step_s(self):
        """Shooting interval T/N (s)."""
        return self.horizon_s / self.horizon_steps

    def weights_for(self, controller_type=None):
        """The weight set of ``controller_type`` (default: this config's)."""
        return getattr(self, controller_type or self.controller_type)
