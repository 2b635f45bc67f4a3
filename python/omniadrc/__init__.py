"""omniadrc: trajectory tracking for omnidirectional robots whose commands arrive late.

The active disturbance rejection controller with a Taylor forward disturbance predictor of
Luviano-Juárez, Ramírez-Neria and González-Sierra (Mathematics 2026, 14(2), 266), the baseline
controllers it is compared with, and a closed-loop simulator. Every number is computed by the
Rust core (``omniadrc._native``), the same code that runs on the robot's STM32F4; this package
adds scenario files, plots and the ``omniadrc`` command line program.

Units are SI (m, s, rad, m/s, rad/s); vectors are float64 numpy arrays ``[x, y, ψ]`` (world
frame) or ``[Vx, Vy, W]`` (body frame). Main entry points:

* :func:`design_observer_gains`: ESO gains for (p, ζ, ω_n, p_d), poles, discrete gains;
* :class:`ExtendedStateObserver`, :class:`Controller` (``proposed``, ``no-prediction``,
  ``state-predictor``, ``sub-predictors``), :class:`Reference`, :class:`OmniKinematics`,
  :class:`VelocityLimits`, :class:`DelayLine`;
* :func:`simulate` (one run of a scenario dict), :func:`simulate_batch` (parallel, GIL
  released), :func:`largest_tracked_delay`;
* :func:`load_scenario`, :func:`apply_overrides`, :func:`validate_scenario` (TOML scenarios);
* :func:`closed_loop_matrix`, :func:`closed_loop_eigenvalues`, :func:`is_hurwitz`
  (Proposition 1).

Invalid configurations raise ``ValueError`` with a message naming the parameter or field.
"""

from omniadrc import _native
from omniadrc._native import (
    CONTROLLER_KINDS,
    HOST_DELAY_CAPACITY,
    MAX_EXTENDED_STATES,
    Controller,
    DelayLine,
    ExtendedStateObserver,
    OmniKinematics,
    Reference,
    VelocityLimits,
    body_to_world,
    builtin_scenario_names,
    closed_loop_eigenvalues,
    closed_loop_matrix,
    delay_samples,
    design_observer_gains,
    disturbance_preset,
    integrate_plant,
    is_hurwitz,
    largest_tracked_delay,
    normalize_scenario,
    pose_error,
    rotation,
    scenario_from_toml,
    scenario_with_delay,
    simulate,
    simulate_batch,
    unwrap_near,
    world_to_body,
    wrap_angle,
)
from omniadrc.scenario import apply_overrides, load_scenario, scenario_names, validate_scenario

__version__: str = _native.__version__

__all__ = [
    "CONTROLLER_KINDS",
    "HOST_DELAY_CAPACITY",
    "MAX_EXTENDED_STATES",
    "Controller",
    "DelayLine",
    "ExtendedStateObserver",
    "OmniKinematics",
    "Reference",
    "VelocityLimits",
    "__version__",
    "apply_overrides",
    "body_to_world",
    "builtin_scenario_names",
    "closed_loop_eigenvalues",
    "closed_loop_matrix",
    "delay_samples",
    "design_observer_gains",
    "disturbance_preset",
    "integrate_plant",
    "is_hurwitz",
    "largest_tracked_delay",
    "load_scenario",
    "normalize_scenario",
    "pose_error",
    "rotation",
    "scenario_from_toml",
    "scenario_names",
    "scenario_with_delay",
    "simulate",
    "simulate_batch",
    "unwrap_near",
    "validate_scenario",
    "world_to_body",
    "wrap_angle",
]
