"""Type stubs of ``omniadrc._native``, the Rust core (pyo3).

Units are SI (m, s, rad, m/s, rad/s). Vectors go in as anything numpy turns into float64 of
the right length and come out as new float64 ``ndarray``s. A bad value raises ``ValueError``
carrying the core's message (one line, naming the parameter or scenario field); a wrong type
raises ``TypeError``.
"""

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar, Literal, TypedDict

import numpy as np
import numpy.typing as npt

__version__: str
#: Largest number of extended states p of the observer.
MAX_EXTENDED_STATES: int
#: Delay-line capacity of the host controllers (samples; 10.24 s at 200 Hz).
HOST_DELAY_CAPACITY: int
#: Delay-line capacity of the board's controllers (samples; 1.28 s at 200 Hz): a fixed delay
#: of at most this many samples, an estimated one of at most one fewer.
BOARD_DELAY_CAPACITY: int
#: The controller kinds, as on the command line.
CONTROLLER_KINDS: list[str]

ArrayLike = npt.ArrayLike
Vec3 = npt.NDArray[np.float64]
Discretization = Literal["exact", "euler"]
ControllerKind = Literal["proposed", "no-prediction", "state-predictor", "sub-predictors"]

class AxisValues(TypedDict):
    """One value per axis: x and y in m (or m·s), ψ in rad (or rad·s)."""

    x: float
    y: float
    psi: float

class Metrics(TypedDict):
    """Tracking metrics of one run, error e = ξ − ξ* with ψ wrapped."""

    rmse: AxisValues
    iae: AxisValues
    peak: AxisValues
    rmse_steady: AxisValues
    iae_steady: AxisValues
    peak_steady: AxisValues
    diverged: bool
    divergence_time: float | None
    horizon_s: float
    steady_start_s: float
    steps: int
    effort: AxisValues
    """RMS of the command's rate of change over the run (body frame, m/s², rad/s²)."""
    effort_steady: AxisValues
    """The same over the steady window."""
    floor: AxisValues
    """σ √(τ³/3) of the scenario's random walk (0 without one)."""
    floor_with_noise: AxisValues
    """The floor with the measurement noise counted: the RMS error of the best possible
    prediction over τ from the noisy poses (steady-state Kalman filter; ≥ ``floor``)."""
    delay_estimate: DelayEstimateMetrics | None
    """With ``[controller.delay_estimation]``: how the estimate followed the plant's delay."""

class DelayEstimateMetrics(TypedDict):
    """How the online delay estimate followed the plant's (nominal) delay."""

    final_s: float
    """The last estimate, s."""
    converged_at_s: float | None
    """First time after which the estimate stays within two samples of the plant's delay."""
    max_error_s: float
    """Largest |estimate − plant delay| over the steady window, s."""

# --- angles -------------------------------------------------------------------------------

def wrap_angle(angle: float | ArrayLike) -> Any:
    """Wraps angles (rad) to (−π, π] (float → float, array → array); non-finite → NaN."""

def tracking_metrics(errors: ArrayLike, sample_time: float) -> dict[str, Any]:
    """RMSE, IAE and peak |e| per axis (the core's ``TrackingMetrics``) of an (n, 3) error
    series (m, m, rad, ψ wrapped) sampled every ``sample_time`` s: keys ``rmse``, ``iae``,
    ``peak`` (each ``{"x", "y", "psi"}``) and ``samples``."""

def command_effort(
    steps: ArrayLike, commands: ArrayLike, sample_time: float, steady_from: int
) -> dict[str, Any]:
    """The command effort (the core's ``CommandEffort``): RMS of (U_k − U_(k−1)) / T_s per axis
    over the pairs of consecutive steps of ``steps`` (increasing indices; a missing step breaks
    the series) with ``commands`` (n, 3) (m/s, m/s, rad/s): ``{"effort", "effort_steady",
    "pairs"}`` (each effort ``{"x", "y", "psi"}`` in m/s² and rad/s², or None without a pair,
    e.g. telemetry of every n-th step only; steady: the steps from ``steady_from``; ``pairs``
    the pairs counted). ``ValueError`` for a bad shape or steps that do not increase."""

def identify_oscillation(
    t: ArrayLike, signals: ArrayLike, lo: float, hi: float
) -> dict[str, Any] | None:
    """The dominant oscillation of the columns of ``signals`` ((n, k), e.g. a run's
    ``disturbance_estimate[:, :2]``, m/s) at the times ``t`` ((n,), s, increasing), with a
    frequency in ``[lo, hi]`` rad/s: per column the least-squares fit
    ``a + b (t − t̄) + c cos ωt + s sin ωt``, ω minimising the summed residual.
    ``{"frequency": rad/s, "amplitude": [per column], "explained": 0–1, "prominence": ≥ 2}``,
    or ``None`` when the range holds no clear peak (none inside it, one explaining under 20 %
    of what a line leaves, or one under twice what any frequency outside its neighbourhood
    explains). The search starts where the record holds three periods. ``ValueError`` naming
    the argument for bad input (too short a record, lengths, non-finite values, the range)."""

def unwrap_near(a: float, previous: float) -> float:
    """``a + 2πk`` closest to ``previous`` (rad)."""

def rotation(psi: float) -> npt.NDArray[np.float64]:
    """The 3×3 rotation R(ψ) of the plant ξ̇ = R(ψ) U + F."""

def body_to_world(psi: float, u: ArrayLike) -> Vec3:
    """R(ψ) u."""

def world_to_body(psi: float, v: ArrayLike) -> Vec3:
    """R(ψ)ᵀ v."""

def pose_error(a: ArrayLike, b: ArrayLike) -> Vec3:
    """a − b with the ψ component wrapped to (−π, π]."""

# --- kinematics ---------------------------------------------------------------------------

class OmniKinematics:
    """Three-wheel omni base: wheel radius r (m), centre-to-wheel L (m), angle δ (rad)."""

    def __init__(self, wheel_radius: float, base_radius: float, delta: float = ...) -> None: ...
    @property
    def wheel_radius(self) -> float: ...
    @property
    def base_radius(self) -> float: ...
    @property
    def delta(self) -> float: ...
    def wheel_speeds(self, body_velocity: ArrayLike) -> Vec3:
        """[ω1, ω2, ω3] (rad/s) for [Vx, Vy, W]."""
    def body_velocity(self, wheel_speeds: ArrayLike) -> Vec3:
        """[Vx, Vy, W] for [ω1, ω2, ω3] (rad/s)."""

class VelocityLimits:
    """Box limits |Vx|, |Vy| (m/s), |W| (rad/s) and an optional wheel-speed limit (rad/s)."""

    def __init__(
        self,
        max_vx: float = ...,
        max_vy: float = ...,
        max_w: float = ...,
        max_wheel_speed: float | None = None,
    ) -> None: ...
    @staticmethod
    def paper_experiment() -> VelocityLimits:
        """0.4 m/s, 0.4 m/s, 3.5 rad/s."""
    @staticmethod
    def unlimited() -> VelocityLimits: ...
    @property
    def max_vx(self) -> float: ...
    @property
    def max_vy(self) -> float: ...
    @property
    def max_w(self) -> float: ...
    @property
    def max_wheel_speed(self) -> float | None: ...
    def saturate(self, body_velocity: ArrayLike, kinematics: OmniKinematics) -> Vec3:
        """Non-finite → zero; clamp per component; scale down to the wheel limit."""

# --- delay line ---------------------------------------------------------------------------

class DelayLine:
    """Ring buffer of the last ``CAPACITY`` pushed 3-vectors; ``get(0)`` is the newest."""

    CAPACITY: ClassVar[int]
    def __init__(self, fill: ArrayLike | None = None) -> None: ...
    def push(self, value: ArrayLike) -> None: ...
    def get(self, samples_ago: int) -> Vec3:
        """The value pushed ``samples_ago`` pushes before the newest (ValueError ≥ CAPACITY)."""
    def fill(self, value: ArrayLike) -> None: ...
    def recent(self, count: int) -> npt.NDArray[np.float64]:
        """The last ``count`` values, (count, 3), oldest first."""
    def __len__(self) -> int: ...

def delay_samples(tau: float, ts: float, capacity: int = ...) -> int:
    """round(τ / T_s); ValueError if negative, non-finite or beyond ``capacity``."""

# --- observer -----------------------------------------------------------------------------

class GainDesign(TypedDict, total=False):
    """Result of :func:`design_observer_gains`."""

    order: int
    continuous: list[float]
    poles: list[list[float]]
    discrete: list[float]
    error_transition: npt.NDArray[np.float64]
    ts: float
    discretization: Discretization

def design_observer_gains(
    order: int,
    zeta: float,
    wn: float,
    pd: float,
    ts: float | None = None,
    discretization: Discretization = "exact",
) -> GainDesign:
    """ESO gains for p = ``order`` extended states, ζ, ω_n (rad/s), p_d (rad/s).

    ``continuous``: ``[l_ξ, l_0, …, l_(p−1)]``, the coefficients s^p … s^0 of
    (s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1); ``poles``: ``[re, im]`` pairs. With ``ts`` (s):
    ``discrete`` (gains L of x_(k+1) = Φ x_k + Γ v_k + L (y_k − C x_k)) and
    ``error_transition`` (Φ − L C of one axis, of the observer as built with ``ts`` in f32).
    """

class ExtendedStateObserver:
    """The three-axis ESO of the paper (f32 state); p = ``order`` extended states per axis."""

    def __init__(
        self,
        order: int,
        zeta: float,
        wn: float,
        pd: float,
        ts: float,
        discretization: Discretization = "exact",
    ) -> None: ...
    def initialize(self, pose: ArrayLike) -> None:
        """ξ̂ = pose, ρ̂ = 0."""
    def reset(self) -> None: ...
    def update(self, measured: ArrayLike | None, applied: ArrayLike) -> None:
        """One sample step with the measured pose (None: open loop) and the applied command."""
    def update_many(
        self, measured: ArrayLike, applied: ArrayLike
    ) -> dict[str, npt.NDArray[np.float64]]:
        """``update`` over rows ((n, 3) each; NaN rows = lost samples): ``pose_estimate``,
        ``disturbance_estimate`` (n, 3) and ``extended_states`` (n, p, 3) after each step."""
    @property
    def pose_estimate(self) -> Vec3: ...
    @property
    def disturbance_estimate(self) -> Vec3: ...
    def extended_state(self, i: int) -> Vec3:
        """ρ̂i (world frame); zero for i ≥ p."""
    def predict_disturbance(self, horizon: float) -> Vec3:
        """F̂(t + τ) = Σ ρ̂i τ^i / i!."""
    @property
    def order(self) -> int: ...
    @property
    def ts(self) -> float: ...
    @property
    def discretization(self) -> Discretization: ...
    @property
    def is_initialized(self) -> bool: ...
    @property
    def gains(self) -> list[float]: ...
    def error_transition(self) -> npt.NDArray[np.float64]:
        """Φ − L C of one axis, (p+1)×(p+1)."""

# --- references ---------------------------------------------------------------------------

Heading = Literal["tangent"] | float

def scenario_reference_samples(
    scenario: Mapping[str, Any],
    ts: ArrayLike,
    start_pose: ArrayLike | None = None,
    start_time: float = 0.0,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The reference a controller of ``scenario`` tracks at the times ``ts`` (s): (poses
    (n, 3), velocities (n, 3)), heading continuous. With ``[start] reference = "blend"`` and
    ``start_pose`` (the first measured pose, m and rad, taken at ``start_time`` s), the core's
    blend from it; else the curve."""

class Reference:
    """A reference trajectory ξ*(t) with its exact derivative (world frame)."""

    @staticmethod
    def paper_simulation() -> Reference: ...
    @staticmethod
    def paper_experiment() -> Reference: ...
    @staticmethod
    def of_scenario(scenario: Mapping[str, Any]) -> Reference:
        """The reference of a scenario's ``[reference]`` table."""
    @staticmethod
    def from_trajectory(trajectory: Mapping[str, Any]) -> Reference:
        """The reference of a wire trajectory dict (a ``start_trajectory``'s ``trajectory``)."""
    @staticmethod
    def lissajous(
        amplitude_x: float,
        amplitude_y: float,
        frequency_x: float,
        frequency_y: float,
        *,
        center_x: float = 0.0,
        center_y: float = 0.0,
        phase_x: float = 0.0,
        phase_y: float = 0.0,
        heading: Heading | None = None,
    ) -> Reference: ...
    @staticmethod
    def ellipse(
        semi_axis_x: float,
        semi_axis_y: float,
        frequency: float,
        *,
        center_x: float = 0.0,
        center_y: float = 0.0,
        phase: float = 0.0,
        heading: Heading | None = None,
    ) -> Reference: ...
    @staticmethod
    def circle(
        radius: float,
        frequency: float,
        *,
        center_x: float = 0.0,
        center_y: float = 0.0,
        phase: float = 0.0,
        heading: Heading | None = None,
    ) -> Reference: ...
    @staticmethod
    def figure_eight(
        amplitude_x: float,
        amplitude_y: float,
        frequency: float,
        *,
        center_x: float = 0.0,
        center_y: float = 0.0,
        heading: Heading | None = None,
    ) -> Reference: ...
    @staticmethod
    def constant(pose: ArrayLike) -> Reference: ...
    def sample(self, t: float) -> tuple[Vec3, Vec3]:
        """(ξ*(t), ξ̇*(t)); a tangent heading is wrapped to (−π, π]."""
    def sample_many(
        self, ts: ArrayLike, continuous: bool = True
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Poses and velocities (n, 3) at the times ``ts``; heading unwrapped if continuous."""

# --- controllers --------------------------------------------------------------------------

class Controller:
    """One of the four tracking controllers, stepped once per sample time."""

    def __init__(
        self,
        kind: ControllerKind = "proposed",
        reference: Reference | None = None,
        *,
        order: int | None = None,
        zeta: float = 1.0,
        wn: float = 2.0,
        pd: float = 20.0,
        ts: float = 0.005,
        tau: float = 0.0,
        k: float | Sequence[float] | None = None,
        discretization: Discretization = "exact",
        limits: VelocityLimits | None = None,
        kinematics: OmniKinematics | None = None,
        stages: int | None = None,
        stage_gain: float | Sequence[float] | None = None,
        error_prediction: Literal["exponential", "in-flight"] = "exponential",
        command_filter: float = 0.0,
    ) -> None:
        """``error_prediction`` and ``command_filter`` (rad/s, 0 = none) apply to the proposed
        controller only; the predictor settings, the blended start and a delay learnt online
        come from a scenario (``from_scenario``)."""
    @staticmethod
    def from_scenario(scenario: Mapping[str, Any]) -> Controller:
        """The scenario's controller exactly as ``simulate`` steps it (every controller,
        observer, predictor, start, limits and robot setting, its reference and initial
        estimate): a tuned design (``tuned.toml``) for a host script's own robot. Refuses an
        invalid scenario and simulation-only settings (the delay-estimation oracle), naming
        the field."""
    def step(self, t: float, measured: ArrayLike | None = None) -> dict[str, Vec3]:
        """One control step; keys ``command_unsaturated``, ``command``, ``applied``,
        ``wheel_speeds``, ``pose_estimate``, ``disturbance_estimate``,
        ``predicted_disturbance``, ``reference_pose``, ``reference_velocity`` and the floats
        ``delay_estimate`` (s, the delay compensated) and ``delay_confidence``."""
    def reset(self, initial_estimate: ArrayLike) -> None: ...
    @property
    def kind(self) -> ControllerKind: ...
    @property
    def tau(self) -> float: ...
    @property
    def delay_samples(self) -> int: ...
    @property
    def ts(self) -> float: ...
    @property
    def order(self) -> int: ...
    @property
    def k(self) -> list[float]: ...
    @property
    def discretization(self) -> Discretization: ...
    @property
    def error_prediction(self) -> Literal["exponential", "in-flight"]: ...
    @property
    def command_filter(self) -> float: ...
    @property
    def stages(self) -> int | None: ...
    @property
    def stage_gain(self) -> list[float] | None:
        """Sub-predictor stage gains K_i per axis (1/s); None for the other controllers."""

# --- stability (Proposition 1) ------------------------------------------------------------

def closed_loop_matrix(
    order: int, zeta: float, wn: float, pd: float, k: float
) -> npt.NDArray[np.float64]:
    """Per-axis A0, (p+2)×(p+2), state order [Δ, δ0 … δ(p−1), ε]."""

def closed_loop_eigenvalues(
    order: int, zeta: float, wn: float, pd: float, k: float
) -> npt.NDArray[np.complex128]:
    """Eigenvalues of the per-axis A0 (computed by the core)."""

def is_hurwitz(order: int, zeta: float, wn: float, pd: float, k: float) -> bool: ...

# --- simulator ----------------------------------------------------------------------------

def simulate(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """One closed-loop run of a scenario dict (TOML structure). Keys: ``t`` (n,), the (n, 3)
    series ``pose``, ``reference``, ``reference_velocity``, ``measured``, ``estimate``,
    ``disturbance``, ``disturbance_estimate``, ``predicted_disturbance``,
    ``command_unsaturated``, ``command``, ``applied``, ``wheel_speeds``, ``error``, the (n,)
    series ``delay_estimate`` (s, the delay the controller compensated) and
    ``delay_confidence`` (0..1, 0 without estimation), and ``metrics`` (:class:`Metrics`)."""

def simulate_batch(
    scenarios: Iterable[Mapping[str, Any]], metrics_only: bool = True
) -> list[Any]:
    """Many runs in parallel, GIL released; metrics dicts (or full results)."""

def normalize_scenario(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The validated scenario with every default filled in."""

def scenario_from_toml(text: str) -> dict[str, Any]:
    """Parses scenario TOML with the simulator's parser (normalised dict)."""

def scenario_to_toml(scenario: Mapping[str, Any]) -> str:
    """The validated scenario as TOML text (reads back to the same scenario)."""

def predictor_settings(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The proposed controller's predictor settings for the scenario (the automatic rule
    resolved): ``mode``, ``terms``, ``filter``, ``outer_filter`` (per axis x, y, psi; rad/s,
    0 = none), ``oscillator`` (rad/s, 0 = none)."""

def scenario_with_delay(scenario: Mapping[str, Any], tau: float) -> dict[str, Any]:
    """The scenario with controller delay τ (s), the plant's delay moved with it, normalised.
    A controller that learns the delay (``[controller.delay_estimation]``) keeps learning it
    around τ: its guess and bounds are scaled by τ / the old delay (the upper bound at most
    what the delay line lets an estimate reach); at τ = 0 the delay is fixed instead."""

def disturbance_preset(name: str, magnitude: float | None = None) -> dict[str, Any]:
    """The ``disturbance`` table of a preset (none, constant, sinusoid, step, slope,
    random-walk)."""

def builtin_scenario_names() -> list[str]:
    """Names of the built-in scenarios (the repository's ``scenarios/`` files), sorted."""

def builtin_scenario_text(name: str) -> str:
    """The TOML text of a built-in scenario, comments included; ``ValueError`` if unknown."""

def board_setup(
    scenario: Mapping[str, Any],
    *,
    speed_kp: float = 0.0,
    speed_ki: float = 0.0,
    speed_ff: float = 0.1,
    telemetry_divider: int = 1,
) -> dict[str, Any]:
    """``{"config", "trajectory", "initial_estimate"}``: the scenario as the board receives it
    (the ``set_config`` body and the ``start_trajectory`` fields, protocol dicts); the one
    mapping from scenario to board (``predictor.mode = auto`` resolved by the core's rule).
    ``ValueError`` naming the field for the one simulation-only setting,
    ``controller.delay_estimation.oracle``."""

def scenario_delay_samples(scenario: Mapping[str, Any]) -> int:
    """``round(controller.delay / run.sample_time)``, the one delay rounding."""

class DelaySearchResult(TypedDict):
    controller: ControllerKind
    largest_tracked_delay: float | None
    first_failed_delay: float | None
    trials: list[dict[str, Any]]

def largest_tracked_delay(
    scenario: Mapping[str, Any],
    controller: ControllerKind,
    search: Mapping[str, Any] | None = None,
    criterion: Mapping[str, Any] | None = None,
) -> DelaySearchResult:
    """Largest delay the controller tracks (bisection over [0, 2] s by default)."""

def integrate_plant(
    initial_pose: ArrayLike,
    commands: ArrayLike,
    ts: float,
    substeps: int = 4,
    delay: float = 0.0,
    disturbance: Mapping[str, Any] | None = None,
    seed: int = 0,
) -> npt.NDArray[np.float64]:
    """The simulator's plant (RK4) driven by held commands; poses at 0, ts, …, n·ts."""

class SimWorld:
    """The simulated robot of a scenario (the simulator's own plant, disturbance, sensor,
    metrics), stepped by a caller that gets its commands elsewhere (a board over the link).

    Per step: ``measure()`` once, then ``advance(applied)``. ``board_delay_samples=None``:
    ``applied`` reaches the wheels at once (the plant's delay model is not used).
    ``board_delay_samples=D``: ``applied`` is a board's ``U(t − D·T_s)``; the plant adds
    τ_plant − D·T_s as ``simulate`` would (ValueError naming ``plant.delay`` if the plant's
    delay can be shorter than the board's)."""

    def __init__(
        self, scenario: Mapping[str, Any], board_delay_samples: int | None = None
    ) -> None: ...
    @property
    def sample_time(self) -> float: ...
    @property
    def steps(self) -> int: ...
    @property
    def board_delay_samples(self) -> int | None: ...
    @property
    def k(self) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def pose(self) -> list[float]:
        """ξ(t_k) (ψ continuous)."""
    @property
    def reference(self) -> list[float]:
        """ξ* of the last ``advance`` (NaN before the first)."""
    @property
    def error(self) -> list[float]:
        """ξ − ξ* of the last ``advance`` (ψ wrapped; NaN before the first)."""
    @property
    def diverged(self) -> bool: ...
    @property
    def done(self) -> bool: ...
    def measure(self) -> list[float] | None:
        """The sensor's sample of ξ(t_k) (ψ wrapped) or None (dropped); once per step."""
    def record_controller_output(self, command: ArrayLike, delay_estimate: float) -> None:
        """The controller's body command (m/s, m/s, rad/s) and delay estimate τ̂ (s) of this
        step, before ``advance``: the metrics' ``effort`` and ``delay_estimate`` (a step
        without it has no output)."""
    def advance(self, applied: ArrayLike) -> bool:
        """Records the error at t_k, integrates to t_(k+1); False once diverged or done."""
    def metrics(self) -> Metrics: ...
    def disturbance(self) -> list[float]:
        """F(t_k) (m/s, m/s, rad/s)."""

# --- wire protocol (host ↔ board; the core's one implementation) --------------------------
# Messages are dicts with a "type" key. Host → board: "pose", "heartbeat", "hello",
# "status_request", "arm", "disarm", "stop", "start_trajectory", "set_config"; board → host:
# "telemetry", "heartbeat_echo", "ack", "session", "status".
# The field layouts are those of omniadrc_core::protocol::message (documented in
# crates/omniadrc-py/src/protocol.rs).

#: Protocol version byte of every frame.
PROTOCOL_VERSION: int
#: Largest payload and largest encoded frame (bytes).
MAX_PAYLOAD: int
MAX_FRAME: int
#: State flag name → bit of the ``state_flags`` field of telemetry and heartbeat echoes.
STATE_FLAGS: dict[str, int]
#: Ack reason name → wire code, and → explanation text.
ACK_REASONS: dict[str, int]
ACK_REASON_TEXT: dict[str, str]
#: Controller name → wire code.
PROTOCOL_CONTROLLERS: dict[str, int]
#: Message type name → body length (bytes).
MESSAGE_BODY_LEN: dict[str, int]
#: Bytes of a link key.
LINK_KEY_LEN: int
#: The key-sector content of a board started insecure on purpose.
INSECURE_KEY_MARKER: bytes

Message = dict[str, Any]

# Message layouts (what decode_* return and encode_* take; "type" names the kind).

class PoseMessage(TypedDict):
    """``"pose"``: a motion-capture sample (m, m, rad); ``valid = False``: occluded."""

    type: Literal["pose"]
    seq: int
    host_time_us: int
    x: float
    y: float
    psi: float
    valid: bool

class HeartbeatMessage(TypedDict):
    """Keep-alive and time-only frame: ``host_time_us`` is the host's clock (pose time base),
    which drives the emulated board's safety clock while no pose arrives."""

    type: Literal["heartbeat"]
    seq: int
    host_time_us: int

class HelloMessage(TypedDict):
    """``"hello"``: opens a session (``host_nonce``: a random non-zero 64-bit number);
    answered by ``"session"``."""

    type: Literal["hello"]
    host_nonce: int
    #: True in lockstep: the timestamps are the simulated robot's time, and an emulated board
    #: judges its link rules on them alone (a real board ignores it).
    virtual_time: bool

class StatusRequestMessage(TypedDict):
    """``"status_request"``: asks how the board is; answered by ``"status"``."""

    type: Literal["status_request"]
    seq: int

class CommandMessage(TypedDict):
    """``"arm"``, ``"disarm"`` and ``"stop"``: acknowledged by ``cmd_seq``."""

    type: Literal["arm", "disarm", "stop"]
    cmd_seq: int

class BoardConfig(TypedDict):
    """The ``config`` of ``set_config`` (the core's ``BoardConfig``; SI units, f32 on the
    wire; ``max_wheel_speed = 0``: no wheel limit)."""

    delay_samples: int
    extended_states: int
    discretization: Discretization | int
    controller: ControllerKind | int
    predictor_stages: int
    sample_time: float
    damping: float
    natural_frequency: float
    extra_pole: float
    tracking_gain: list[float]
    max_vx: float
    max_vy: float
    max_w: float
    max_wheel_speed: float
    wheel_radius: float
    base_radius: float
    wheel_angle: float
    speed_kp: float
    speed_ki: float
    speed_ff: float
    telemetry_divider: int
    delay_estimation: WireDelayEstimation | None
    """Online delay estimation (proposed controller only); ``None``: the delay is fixed."""
    stage_gain: list[float]
    """Sub-predictor stage gain per axis, 1/s (the sub-predictor controller only)."""
    predictor: WirePredictor
    """The disturbance predictor (``predictor.mode = auto`` resolved by the host)."""
    error_prediction: Literal["exponential", "in-flight"]
    """``controller.error_prediction``."""
    blend_start: WireBlendStart | None
    """``[start] reference = "blend"`` and its limits; ``None``: the curve from t = 0."""
    command_filter: float
    """``controller.command_filter``: the command filter's cut-off, rad/s (0 = none)."""

class WirePredictor(TypedDict):
    """``BoardConfig.predictor``: the core's ``PredictorSettings`` per axis (x, y, ψ)."""

    terms: list[int]
    """Taylor terms q (1 .. MAX_EXTENDED_STATES, clamped to p)."""
    filter_bandwidth: list[float]
    """Filter bandwidth ω_f, rad/s (0 = none)."""
    outer_bandwidth: list[float]
    """Outer filter bandwidth ω_0, rad/s (0 = none)."""
    oscillator: float
    """Frequency ω of the oscillator disturbance model, rad/s (0 = off)."""

class WireBlendStart(TypedDict):
    """``BoardConfig.blend_start``: the core's ``BlendLimits``."""

    duration: float
    """Shortest join time, s."""
    max_speed: float
    """m/s."""
    max_acceleration: float
    """m/s²."""
    max_turn_rate: float
    """rad/s."""
    max_angular_acceleration: float
    """rad/s²."""

class WireDelayEstimation(TypedDict):
    """``BoardConfig.delay_estimation``: the core's ``DelayEstimationSettings``
    (``[controller.delay_estimation]`` without ``oracle``; s, s/s, m/s)."""

    initial: float
    min: float
    max: float
    window: float
    max_rate: float
    min_confidence: float
    probe_amplitude: float

class SetConfigMessage(TypedDict):
    type: Literal["set_config"]
    cmd_seq: int
    config: BoardConfig

class StartTrajectoryMessage(TypedDict):
    """``trajectory``: ``{"kind": "paper_experiment" | "paper_simulation"}``, a Lissajous
    ``{"kind": "lissajous", cx, cy, ax, ay, wx, wy, phx, phy, heading}`` or
    ``{"kind": "constant", x, y, psi}``."""

    type: Literal["start_trajectory"]
    cmd_seq: int
    start_time_us: int
    trajectory: dict[str, Any]
    initial_estimate: list[float] | None

class TelemetryCounters(TypedDict):
    """The board's link counters (since boot)."""

    crc_errors: int
    decode_errors: int
    rejected_poses: int
    stale_poses: int
    dropped_bytes: int
    tx_dropped: int
    unauthenticated_frames: int

class Telemetry(TypedDict):
    """``"telemetry"``: the board's answer to pose ``pose_seq`` (vectors as 3-lists; body
    frame m/s, rad/s for commands, rad/s for wheel speeds; ``state_flags``: bits of
    :data:`STATE_FLAGS`)."""

    type: Literal["telemetry"]
    pose_seq: int
    step: int
    board_time_us: int
    estimate: list[float]
    predicted_disturbance: list[float]
    command_unsaturated: list[float]
    command: list[float]
    applied: list[float]
    wheel_speeds: list[float]
    state_flags: int
    counters: TelemetryCounters
    step_cost: int
    delay_estimate: float
    """The delay the step compensated, s: τ̂ with estimation, else the configured delay; 0 on
    a frame without a control step (before the trajectory runs, a safety report)."""
    delay_confidence: float
    """The estimator's confidence in [0, 1]; 0 without estimation and without a step."""

class HeartbeatEcho(TypedDict):
    type: Literal["heartbeat_echo"]
    seq: int
    board_time_us: int
    state_flags: int

class Ack(TypedDict):
    """``reason``: a key of :data:`ACK_REASONS`."""

    type: Literal["ack"]
    cmd_seq: int
    accepted: bool
    reason: str

class SessionReply(TypedDict):
    """``"session"``: the answer to ``"hello"``; refused (``reason`` ``"session_busy"``) while
    the board is armed under another session."""

    type: Literal["session"]
    host_nonce: int
    boot_nonce: int
    accepted: bool
    reason: str
    state_flags: int
    session: int
    tag: int

class SafetyEvent(TypedDict):
    """The board zeroed its command or disarmed on its own, ``since_valid_us`` (µs) after the
    last measured pose on its safety clock (``0xFFFFFFFF``: it had none)."""

    kind: Literal["zero_command", "disarm"]
    since_valid_us: int

class StatusReport(TypedDict):
    """``"status"``: how the board is (``session_nonce`` 0: no session since reset)."""

    type: Literal["status"]
    seq: int
    board_time_us: int
    state_flags: int
    session_nonce: int
    boot_nonce: int
    sessions: int
    counters: TelemetryCounters
    last_safety_event: SafetyEvent | None

class DecodeErrorRecord(TypedDict):
    """What :meth:`FrameDecoder.feed` gives for a frame that does not decode."""

    type: Literal["error"]
    error: str
    message: str
    cmd_seq: int | None

def encode_host(message: Mapping[str, Any]) -> bytes:
    """A host → board message dict as one whole frame (COBS + CRC, 0x00 delimiter included),
    unsigned (counter and tag zero: a board refuses it; :class:`LinkAuth` signs)."""

class LinkAuth:
    """The host's link authentication (``docs/security.md``): signs the frames it encodes,
    takes the board's session reply. ``key`` None: the public all-zero key."""

    def __init__(self, key: bytes | None = None) -> None: ...
    def encode(self, message: Mapping[str, Any]) -> bytes:
        """The message as a whole signed frame (the next counter)."""
    def accept_reply(self, reply: Mapping[str, Any]) -> bool:
        """True when the session reply's tag verifies under our key (an accepted one then
        gives the session key)."""
    @property
    def has_session(self) -> bool: ...
    @property
    def counter(self) -> int: ...
    @property
    def keyed(self) -> bool: ...

def link_key_kind(sector: bytes) -> Literal["missing", "insecure", "key"]:
    """What a board makes of 32 key-sector bytes."""

def encode_board(message: Mapping[str, Any]) -> bytes:
    """A board → host message dict as one whole frame."""

def decode_host(frame: bytes) -> Message:
    """One host → board frame (with or without its trailing 0x00) as a message dict."""

def decode_board(frame: bytes) -> Message:
    """One board → host frame as a message dict."""

def state_flag_names(flags: int) -> list[str]:
    """The names of the state flag bits set in ``flags``."""

class FrameDecoder:
    """Streaming decoder: splits bytes into messages (resynchronises after corruption)."""

    def __init__(
        self, direction: Literal["board", "host"] = "board", replay_check: bool = False
    ) -> None: ...
    @property
    def direction(self) -> Literal["board", "host"]: ...
    def feed(self, data: bytes) -> list[Message]:
        """Decoded messages, and error records ``{"type": "error", "error": kind,
        "message": text, "cmd_seq": int | None}``, for every frame completed by ``data``."""
    @property
    def counters(self) -> dict[str, int]:
        """frames, cobs_errors, overflow_errors, too_short_errors, crc_errors,
        version_errors, type_errors, length_errors, field_errors, dropped_bytes,
        decode_errors, unauthenticated."""
    @property
    def in_frame(self) -> bool: ...
    def reset(self) -> None: ...
    def reset_counters(self) -> None: ...
    def reset_replay(self) -> None: ...

class HostBoard:
    """The board's supervisor (the firmware's decision logic, from the core) on the host,
    behind a byte stream: ``hostboard://NAME`` (:mod:`omniadrc.link.protocol_hostboard`).
    Time is the caller's (``now_us``, µs, never decreasing; ``ValueError`` otherwise).
    ``key``: the 32 bytes of its key sector (``None``: no key, arming refused)."""

    def __init__(self, boot_nonce: int, key: bytes | None = None) -> None: ...
    def receive(self, data: bytes, now_us: int) -> None:
        """Received bytes, with one main-loop pass after each frame delimiter and at the end."""
    def update(self, now_us: int) -> None:
        """One main-loop pass without input (the board's timer rules)."""
    def take_output(self) -> bytes:
        """What the board sent since the last call (COBS frames, 0x00-delimited)."""
    @property
    def pending(self) -> int: ...
    @property
    def motors_enabled(self) -> bool: ...
    @property
    def motor_duties(self) -> list[float]:
        """The three duties, each in [-1, 1]; zero while disabled."""
    @property
    def armed(self) -> bool: ...
    @property
    def running(self) -> bool: ...
    @property
    def steps(self) -> int: ...
    @property
    def now_us(self) -> int: ...

class PoseGate:
    """The board's pose acceptance rule (increasing seq, non-decreasing time, finite, in range)."""

    def __init__(
        self,
        max_abs_x: float | None = None,
        max_abs_y: float | None = None,
        max_abs_psi: float | None = None,
    ) -> None: ...
    def check(
        self, pose: Mapping[str, Any]
    ) -> Literal[
        "measured", "occluded", "duplicate", "older", "non_finite", "out_of_range", "implausible"
    ]: ...
    @property
    def last(self) -> tuple[int, int] | None:
        """(seq, host_time_us) of the last accepted sample."""
    def reset(self) -> None: ...
