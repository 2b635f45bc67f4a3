//! On-chip test image: checks of the core crate and of f32 / the FPU on the emulated
//! Cortex-M4F (QEMU netduinoplus2). Prints one `PASS name` / `FAIL name: detail` line per
//! check through semihosting, then `N passed, N failed`, and exits QEMU with 0 (all passed)
//! or 1 through SYS_EXIT_EXTENDED. Run it with `scripts/firmware.sh test`.
//!
//! The checks compare against properties (identities, convergence, bounds) and published
//! constants (the paper's gains), never against numbers produced by the host.
#![no_std]
#![no_main]

use core::fmt::Write;

use cortex_m_rt::entry;
use omniadrc_firmware::board::{semihosting, ActiveBoard, Board};

/// Collects results and prints them.
struct Checks {
    passed: u32,
    failed: u32,
}

impl Checks {
    fn check(&mut self, name: &str, ok: bool, detail: core::fmt::Arguments<'_>) {
        let mut out = semihosting::Console;
        if ok {
            self.passed += 1;
            let _ = writeln!(out, "PASS {name}");
        } else {
            self.failed += 1;
            let _ = writeln!(out, "FAIL {name}: {detail}");
        }
    }
}

/// `|a − b| ≤ tol`.
fn close(a: f32, b: f32, tol: f32) -> bool {
    libm::fabsf(a - b) <= tol
}

/// The FPU is on (CPACR CP10/CP11 full access, set by cortex-m-rt for eabihf) and IEEE-754
/// single precision behaves: rounding of 0.1 + 0.2, fused multiply-add, sqrt, NaN ordering,
/// subnormals and infinities.
fn fpu(c: &mut Checks) {
    let x = core::hint::black_box(0.1f32);
    let y = core::hint::black_box(0.2f32);
    c.check(
        "fpu_add_rounding",
        (x + y).to_bits() == 0.3f32.to_bits() || (x + y).to_bits() == 0x3E99_999A,
        format_args!("0.1 + 0.2 = {:#x}", (x + y).to_bits()),
    );
    let two = core::hint::black_box(2.0f32);
    let r = libm::sqrtf(two);
    c.check(
        "fpu_sqrt_correctly_rounded",
        r.to_bits() == 0x3FB5_04F3,
        format_args!("sqrtf(2) = {:#x}", r.to_bits()),
    );
    let nan = core::hint::black_box(f32::NAN);
    // The point is the FPU's compare instructions on NaN: the negated and self comparisons
    // are what is tested.
    #[allow(clippy::neg_cmp_op_on_partial_ord, clippy::eq_op)]
    c.check(
        "fpu_nan_compares_false",
        !(nan < 1.0) && !(nan >= 1.0) && nan != nan,
        format_args!("NaN ordering"),
    );
    let tiny = core::hint::black_box(f32::MIN_POSITIVE);
    let sub = tiny / 4.0;
    c.check(
        "fpu_subnormal_or_flush",
        sub >= 0.0 && sub < tiny,
        format_args!("MIN_POSITIVE/4 = {:e}", sub),
    );
    let big = core::hint::black_box(f32::MAX);
    c.check(
        "fpu_overflow_to_inf",
        (big * 2.0).is_infinite(),
        format_args!("MAX*2 = {}", big * 2.0),
    );
}

/// libm identities on the target: sin² + cos² = 1, atan2 quadrants, exp/ln inverse.
fn libm_identities(c: &mut Checks) {
    let mut worst = 0.0f32;
    let mut a = -10.0f32;
    while a <= 10.0 {
        let s = libm::sinf(a);
        let co = libm::cosf(a);
        worst = worst.max(libm::fabsf(s * s + co * co - 1.0));
        a += 0.37;
    }
    c.check(
        "libm_sin2_cos2",
        worst <= 4.0 * f32::EPSILON,
        format_args!("max |sin²+cos²−1| = {:e}", worst),
    );
    let q = [
        libm::atan2f(1.0, 1.0),
        libm::atan2f(1.0, -1.0),
        libm::atan2f(-1.0, -1.0),
        libm::atan2f(-1.0, 1.0),
    ];
    let pi = core::f32::consts::PI;
    c.check(
        "libm_atan2_quadrants",
        close(q[0], pi / 4.0, 1e-6)
            && close(q[1], 3.0 * pi / 4.0, 1e-6)
            && close(q[2], -3.0 * pi / 4.0, 1e-6)
            && close(q[3], -pi / 4.0, 1e-6),
        format_args!("{:?}", q),
    );
    let e = libm::logf(libm::expf(core::hint::black_box(1.2345f32)));
    c.check(
        "libm_exp_log_inverse",
        close(e, 1.2345, 1e-6),
        format_args!("ln(exp(1.2345)) = {}", e),
    );
}

// ------------------------------------------------------------------------------ angle

fn angles(c: &mut Checks) {
    use omniadrc_core::angle::{pose_error, unwrap_near, wrap_angle, Pose};
    let pi = core::f32::consts::PI;
    let mut in_range = true;
    let mut multiple = true;
    let mut idempotent = true;
    let mut a = -1000.0f32;
    while a < 1000.0 {
        let w = wrap_angle(a);
        in_range &= w > -pi && w <= pi;
        // a − w is an integer multiple of 2π (to the f32 rounding of a).
        let k = (a - w) / core::f32::consts::TAU;
        multiple &= close(k, libm::roundf(k), 1e-3);
        idempotent &= wrap_angle(w) == w;
        a += 7.77;
    }
    c.check(
        "wrap_angle_range",
        in_range,
        format_args!("a result outside (−π, π]"),
    );
    c.check(
        "wrap_angle_shift_is_2pi_k",
        multiple,
        format_args!("a − wrap(a) ≠ 2πk"),
    );
    c.check(
        "wrap_angle_idempotent",
        idempotent,
        format_args!("wrap(wrap(a)) ≠ wrap(a)"),
    );
    c.check(
        "wrap_angle_minus_pi_to_pi",
        wrap_angle(-pi) == pi && wrap_angle(pi) == pi && wrap_angle(f32::NAN).is_nan(),
        format_args!("wrap(−π) = {}", wrap_angle(-pi)),
    );
    let u = unwrap_near(0.1, 6.0);
    c.check(
        "unwrap_near_closest",
        libm::fabsf(u - 6.0) <= pi && close(wrap_angle(u), 0.1, 1e-5),
        format_args!("unwrap_near(0.1, 6) = {u}"),
    );
    let e = pose_error(&Pose::new(1.0, 2.0, 3.1), &Pose::new(0.5, 1.0, -3.1));
    c.check(
        "pose_error_wraps_heading",
        close(e.x, 0.5, 1e-6) && close(e.y, 1.0, 1e-6) && close(e.z, 6.2 - 2.0 * pi, 1e-5),
        format_args!("{:?}", [e.x, e.y, e.z]),
    );
}

// ------------------------------------------------------------------------------ kinematics

fn kinematics(c: &mut Checks) {
    use omniadrc_core::angle::BodyVelocity;
    use omniadrc_core::kinematics::{OmniKinematics, VelocityLimits, PAPER_DELTA};
    let kin = match OmniKinematics::new(0.05, 0.15, PAPER_DELTA) {
        Ok(k) => k,
        Err(e) => {
            c.check("kinematics_new", false, format_args!("{e}"));
            return;
        }
    };
    let mut worst = 0.0f32;
    for i in 0..50 {
        let f = i as f32;
        let u = BodyVelocity::new(
            libm::sinf(f * 0.7) * 0.4,
            libm::cosf(f * 1.3) * 0.4,
            libm::sinf(f * 0.31) * 3.0,
        );
        let back = kin.body_velocity(&kin.wheel_speeds(&u));
        worst = worst.max((back - u).amax());
    }
    c.check(
        "kinematics_round_trip",
        worst <= 1e-5,
        format_args!("max |J⁻¹(J u) − u| = {worst:e}"),
    );
    let w = kin.wheel_speeds(&BodyVelocity::new(0.0, 0.0, 2.0));
    c.check(
        "kinematics_pure_rotation_equal_wheels",
        close(w[0], w[1], 1e-5) && close(w[1], w[2], 1e-5) && close(w[0], 0.15 * 2.0 / 0.05, 1e-4),
        format_args!("{w:?}"),
    );
    let w = kin.wheel_speeds(&BodyVelocity::new(0.0, 0.3, 0.0));
    c.check(
        "kinematics_third_wheel_still_along_its_axle",
        libm::fabsf(w[2]) <= 1e-6 && close(w[0], -w[1], 1e-5),
        format_args!("{w:?}"),
    );
    let limits = VelocityLimits {
        max_wheel_speed: Some(5.0),
        ..VelocityLimits::paper_experiment()
    };
    let s = limits.saturate(&BodyVelocity::new(1.0, -1.0, 9.0), &kin);
    let peak = kin
        .wheel_speeds(&s)
        .iter()
        .fold(0.0f32, |m, v| m.max(libm::fabsf(*v)));
    c.check(
        "saturation_respects_limits",
        libm::fabsf(s.x) <= 0.4
            && libm::fabsf(s.y) <= 0.4
            && libm::fabsf(s.z) <= 3.5
            && peak <= 5.0 + 1e-4,
        format_args!("{:?}, peak wheel {peak}", [s.x, s.y, s.z]),
    );
    let nan = limits.saturate(&BodyVelocity::new(f32::NAN, 0.1, 0.1), &kin);
    c.check(
        "saturation_non_finite_to_zero",
        nan == BodyVelocity::zeros(),
        format_args!("{:?}", [nan.x, nan.y, nan.z]),
    );
}

// ------------------------------------------------------------------------------ delay line

fn delay_line(c: &mut Checks) {
    use omniadrc_core::delay_line::{delay_samples, DelayLine};
    let mut line: DelayLine<u32, 256> = DelayLine::new(0);
    for i in 1..=1000u32 {
        line.push(i);
    }
    let mut ok = true;
    for d in 0..256 {
        ok &= line.get(d) == Ok(1000 - d as u32);
    }
    c.check(
        "delay_line_returns_pushed_d_ago",
        ok,
        format_args!("a sample at the wrong age"),
    );
    c.check(
        "delay_line_beyond_capacity_is_error",
        line.get(256).is_err(),
        format_args!("get(256) on a 256-sample line"),
    );
    c.check(
        "delay_samples_rounding_and_capacity",
        delay_samples(0.2, 0.005, 256) == Ok(40)
            && delay_samples(1.0, 0.005, 256) == Ok(200)
            && delay_samples(1.5, 0.005, 256).is_err(),
        format_args!("{:?}", delay_samples(0.2, 0.005, 256)),
    );
}

// ------------------------------------------------------------------------------ observer

fn observer(c: &mut Checks) {
    use omniadrc_core::angle::{BodyVelocity, Pose};
    use omniadrc_core::observer::{Discretization, ExtendedStateObserver, ObserverDesign};
    // The paper's printed coefficients (docs/method.md §3), gains from ξ̂ to the last state.
    let cases: [(ObserverDesign, &[f64]); 2] = [
        (
            ObserverDesign::paper_simulation(),
            &[275.0, 20825.0, 260000.0, 422500.0],
        ),
        (
            ObserverDesign::paper_experiment(),
            &[84.0, 2724.0, 41920.0, 297600.0, 768000.0, 640000.0],
        ),
    ];
    for (i, (design, expected)) in cases.iter().enumerate() {
        let name = [
            "observer_gains_paper_simulation",
            "observer_gains_paper_experiment",
        ][i];
        match design.continuous_gains() {
            Ok(g) => {
                let ok = g.len == expected.len()
                    && g.as_slice()
                        .iter()
                        .zip(expected.iter())
                        .all(|(a, b)| (a - b).abs() <= 1e-6 * b);
                c.check(name, ok, format_args!("{:?}", g.as_slice()));
            }
            Err(e) => c.check(name, false, format_args!("{e}")),
        }
    }

    // ESO on the plant ξ̇ = R(ψ) U + F with a constant F: ρ̂0 → F. Plant: 20 Euler sub-steps
    // per sample (an oracle independent of the observer's discretisation).
    let ts = 0.005f32;
    let f = [0.05f32, -0.03, 0.2];
    let u = BodyVelocity::new(0.1, 0.05, 0.3);
    for (name, design) in [
        (
            "eso_constant_disturbance_p3",
            ObserverDesign::paper_simulation(),
        ),
        (
            "eso_constant_disturbance_p5",
            ObserverDesign::paper_experiment(),
        ),
    ] {
        let mut eso = match ExtendedStateObserver::new(&design, ts, Discretization::Exact) {
            Ok(o) => o,
            Err(e) => {
                c.check(name, false, format_args!("{e}"));
                continue;
            }
        };
        let mut x = [0.3f32, -0.2, 0.1];
        eso.initialize(&Pose::new(x[0], x[1], x[2]));
        for _ in 0..2000 {
            let y = Pose::new(x[0], x[1], x[2]);
            eso.update(Some(&y), &u);
            plant_step(&mut x, &u, &f, ts);
        }
        let d = eso.extended_state(0);
        let err = libm::fabsf(d.x - f[0])
            .max(libm::fabsf(d.y - f[1]))
            .max(libm::fabsf(d.z - f[2]));
        c.check(
            name,
            err <= 1e-3,
            format_args!("ρ̂0 = {:?}, F = {f:?}", [d.x, d.y, d.z]),
        );
    }
}

/// ξ ← ξ + ∫ (R(ψ) U + F) over `ts` (20 forward-Euler sub-steps): the test's own plant.
fn plant_step(x: &mut [f32; 3], u: &omniadrc_core::angle::BodyVelocity, f: &[f32; 3], ts: f32) {
    let h = ts / 20.0;
    for _ in 0..20 {
        let (s, co) = (libm::sinf(x[2]), libm::cosf(x[2]));
        x[0] += h * (co * u.x - s * u.y + f[0]);
        x[1] += h * (s * u.x + co * u.y + f[1]);
        x[2] += h * (u.z + f[2]);
    }
}

// ------------------------------------------------------------------------------ predictor

fn predictor(c: &mut Checks) {
    use omniadrc_core::angle::{BodyVelocity, Pose};
    use omniadrc_core::observer::{Discretization, ExtendedStateObserver, ObserverDesign};
    use omniadrc_core::predictor::{predict_disturbance, taylor_extrapolate};
    // Taylor sum of a cubic's derivatives is exact: f = 1 + 2t + 3t² + 4t³ at t = 0.
    let p = taylor_extrapolate(&[1.0, 2.0, 6.0, 24.0], 0.5);
    c.check(
        "taylor_exact_for_cubic",
        close(p, 1.0 + 1.0 + 0.75 + 0.5, 1e-6),
        format_args!("{p}"),
    );
    // A ramp disturbance F(t) = a + b t seen by a p = 3 ESO: F̂(t + τ) → a + b (t + τ).
    let ts = 0.005f32;
    let design = ObserverDesign::paper_simulation();
    let Ok(mut eso) = ExtendedStateObserver::new(&design, ts, Discretization::Exact) else {
        c.check("predictor_ramp", false, format_args!("observer"));
        return;
    };
    let u = BodyVelocity::zeros();
    let mut x = [0.0f32; 3];
    eso.initialize(&Pose::new(0.0, 0.0, 0.0));
    let (a, b) = (0.02f32, 0.01f32);
    let steps = 2000;
    for k in 0..steps {
        let y = Pose::new(x[0], x[1], x[2]);
        eso.update(Some(&y), &u);
        let t = k as f32 * ts;
        // The disturbance over this sample, at its midpoint.
        let fk = a + b * (t + 0.5 * ts);
        plant_step(&mut x, &u, &[fk, -fk, 0.0], ts);
    }
    // After `steps` updates the estimate refers to t = steps · ts.
    let tau = 0.2;
    let t_now = steps as f32 * ts;
    let pred = predict_disturbance(&eso, tau);
    let expected = a + b * (t_now + tau);
    c.check(
        "predictor_ramp_disturbance",
        close(pred.x, expected, 5e-4) && close(pred.y, -expected, 5e-4),
        format_args!("F̂(t+τ) = {:?}, expected ±{expected}", [pred.x, pred.y]),
    );
}

// ------------------------------------------------------------------------------ stability

fn stability(c: &mut Checks) {
    use omniadrc_core::observer::ObserverDesign;
    use omniadrc_core::stability::is_hurwitz;
    let ok = [
        ObserverDesign::paper_simulation(),
        ObserverDesign::paper_experiment(),
    ]
    .iter()
    .all(|d| is_hurwitz(d, 1.5) == Ok(true));
    c.check(
        "proposition1_hurwitz_paper_designs",
        ok,
        format_args!("A0 not Hurwitz"),
    );
    let unstable = is_hurwitz(&ObserverDesign::paper_experiment(), -1.0);
    c.check(
        "proposition1_negative_gain_not_hurwitz",
        unstable == Ok(false),
        format_args!("{unstable:?}"),
    );
}

// ------------------------------------------------------------------------------ controller

fn controller(c: &mut Checks) {
    use omniadrc_core::angle::{wrap_angle, BodyVelocity, Pose};
    use omniadrc_core::controller::{
        ControllerConfig, PredictiveAdrc, TrackingController, BOARD_DELAY_CAPACITY,
    };
    use omniadrc_core::kinematics::{OmniKinematics, PAPER_DELTA};
    use omniadrc_core::observer::ObserverDesign;
    use omniadrc_core::reference::Reference;

    let ts = 0.005f32;
    let d = 40; // τ = 0.2 s, the paper's largest well-handled delay
    let Ok(kin) = OmniKinematics::new(0.05, 0.15, PAPER_DELTA) else {
        c.check("controller_config", false, format_args!("kinematics"));
        return;
    };
    let config = ControllerConfig::with_defaults(ObserverDesign::paper_experiment(), ts, d, kin);
    let reference = Reference::paper_experiment();
    let mut ctrl = match PredictiveAdrc::<BOARD_DELAY_CAPACITY>::new(&config, reference) {
        Ok(c) => c,
        Err(e) => {
            c.check("controller_new", false, format_args!("{e}"));
            return;
        }
    };
    ctrl.reset(&Pose::new(0.5, 0.0, 0.0));
    // The robot starts off the reference and feels a constant disturbance.
    let mut x = [0.55f32, 0.061, 0.3];
    let f = [0.03f32, -0.02, 0.1];
    let mut history = [BodyVelocity::zeros(); 64];
    let mut delay_ok = true;
    let mut bounded = true;
    let mut finite = true;
    let mut late_error = 0.0f32;
    let steps = 6000; // 30 s
    for k in 0..steps {
        let t = (f64::from(k as u32) * f64::from(ts)) as f32;
        let y = Pose::new(x[0], x[1], x[2]);
        let out = ctrl.step(t, Some(&y));
        // applied(k) = command(k − d): the imposed delay lives in the controller's line.
        history[k % 64] = out.command;
        if k >= d {
            delay_ok &= out.applied == history[(k - d) % 64];
        } else {
            delay_ok &= out.applied == BodyVelocity::zeros();
        }
        bounded &= libm::fabsf(out.command.x) <= 0.4
            && libm::fabsf(out.command.y) <= 0.4
            && libm::fabsf(out.command.z) <= 3.5;
        finite &= out.command.iter().all(|v| v.is_finite());
        plant_step(&mut x, &out.applied, &f, ts);
        if k >= steps - 1000 {
            let r = reference.sample(t + ts).pose;
            let e = libm::fabsf(x[0] - r.x)
                .max(libm::fabsf(x[1] - r.y))
                .max(libm::fabsf(wrap_angle(x[2] - r.z)));
            late_error = late_error.max(e);
        }
    }
    c.check(
        "controller_applied_is_command_d_ago",
        delay_ok,
        format_args!("delay line order"),
    );
    c.check(
        "controller_command_within_limits",
        bounded,
        format_args!("command beyond limits"),
    );
    c.check(
        "controller_command_finite",
        finite,
        format_args!("non-finite command"),
    );
    c.check(
        "controller_tracks_with_delay_and_disturbance",
        late_error <= 0.005,
        format_args!("max tracking error over the last 5 s = {late_error}"),
    );
}

// ------------------------------------------------------------------------------ protocol

fn protocol(c: &mut Checks) {
    use omniadrc_core::protocol::crc::{crc32, CRC32_CHECK};
    use omniadrc_core::protocol::{
        decode_board_frame, decode_host_frame, encode_board, encode_host, AckReason, BoardMessage,
        HostMessage, LinkCounters, PayloadDecoder, PoseSample, Telemetry, TrajectoryKind,
        MAX_FRAME,
    };
    c.check(
        "crc32_check_value",
        crc32(b"123456789") == CRC32_CHECK && CRC32_CHECK == 0xCBF4_3926,
        format_args!("{:#x}", crc32(b"123456789")),
    );
    let pose = HostMessage::Pose(PoseSample {
        seq: 7,
        host_time_us: 123_456_789,
        x: 0.5,
        y: -0.25,
        psi: 3.0,
        valid: true,
    });
    let start = HostMessage::StartTrajectory {
        cmd_seq: 3,
        kind: TrajectoryKind::Constant {
            x: 1.0,
            y: 2.0,
            psi: 0.5,
        },
        start_time_us: 99,
        initial_estimate: Some([0.5, 0.0, 0.0]),
    };
    let mut all_ok = true;
    let mut frame = [0u8; MAX_FRAME];
    for m in [
        pose,
        start,
        HostMessage::Arm { cmd_seq: 65535 },
        HostMessage::Heartbeat {
            seq: 0,
            host_time_us: 0,
        },
    ] {
        let ok = match encode_host(&m, &mut frame) {
            Ok(n) => {
                frame[n - 1] == 0
                    && !frame[..n - 1].contains(&0)
                    && decode_host_frame(&frame[..n]) == Ok(m)
            }
            Err(_) => false,
        };
        all_ok &= ok;
    }
    c.check(
        "protocol_host_round_trip",
        all_ok,
        format_args!("a host message did not round-trip"),
    );
    let telemetry = BoardMessage::Telemetry(Telemetry {
        pose_seq: 1,
        step: 2,
        board_time_us: 3,
        estimate: [0.1, 0.2, 0.3],
        predicted_disturbance: [f32::NAN, 0.0, -0.0],
        command_unsaturated: [1.0; 3],
        command: [0.4; 3],
        applied: [0.0; 3],
        wheel_speeds: [5.0, -5.0, 1.0],
        state_flags: 0x1FFF,
        counters: LinkCounters {
            crc_errors: 1,
            decode_errors: 2,
            rejected_poses: 3,
            stale_poses: 4,
            dropped_bytes: 5,
            tx_dropped: 6,
            unauthenticated_frames: 7,
        },
        step_cost: 4321,
        delay_estimate: 0.2,
        delay_confidence: 0.9,
    });
    let n = encode_board(&telemetry, &mut frame).unwrap_or(0);
    // NaN ≠ NaN: compare the re-encoding byte for byte instead.
    let mut again = [0u8; MAX_FRAME];
    let same = match decode_board_frame(&frame[..n]) {
        Ok(m) => encode_board(&m, &mut again).is_ok_and(|k| again[..k] == frame[..n]),
        Err(_) => false,
    };
    c.check(
        "protocol_telemetry_round_trip",
        n > 0 && same,
        format_args!("{n}-byte frame"),
    );
    let ack = BoardMessage::Ack {
        cmd_seq: 9,
        accepted: false,
        reason: AckReason::LinkDown,
    };
    let n = encode_board(&ack, &mut frame).unwrap_or(0);
    c.check(
        "protocol_ack_round_trip",
        n > 0 && decode_board_frame(&frame[..n]) == Ok(ack),
        format_args!("{n}-byte frame"),
    );

    // Link authentication on the chip: a signed frame verifies once; its replay and an
    // unsigned one are refused.
    {
        use omniadrc_core::protocol::{encode_host_payload, encode_host_payload_signed, Frame};
        use omniadrc_core::protocol::{BoardAuth, HostAuth, LinkKey, MAX_PAYLOAD};
        let key = [0x3C; 32];
        let mut board = BoardAuth::new(LinkKey::Key(key));
        board.open_session(5, 6, 1);
        let mut host = HostAuth::new(&key);
        host.set_session(5, 6, 1);
        let mut p = [0u8; MAX_PAYLOAD];
        let mut u = [0u8; MAX_PAYLOAD];
        let n = encode_host_payload_signed(&pose, &mut host, &mut p).unwrap_or(0);
        let k = encode_host_payload(&pose, &mut u).unwrap_or(0);
        let mut verify = |b: &[u8]| Frame::verify(b).map(|f| board.verify(&f).is_ok());
        let first = verify(&p[..n]);
        let replay = verify(&p[..n]);
        let unsigned = verify(&u[..k]);
        c.check(
            "auth_signed_once_replay_and_unsigned_refused",
            first == Ok(true) && replay == Ok(false) && unsigned == Ok(false),
            format_args!("{first:?} {replay:?} {unsigned:?}"),
        );
    }

    // Stream decoder: garbage, a corrupted frame, then a good one: exactly the good one
    // comes out, the corrupted one is counted.
    let mut decoder = PayloadDecoder::new();
    let n = encode_host(&pose, &mut frame).unwrap_or(0);
    let mut corrupted = frame;
    corrupted[5] ^= 0x10;
    let mut got = 0;
    let mut wrong = 0;
    let streams: [&[u8]; 3] = [&[0x55, 0xAA, 0x13, 0x00], &corrupted[..n], &frame[..n]];
    for stream in streams {
        for &b in stream {
            if let Some(r) = decoder.push_host(b) {
                match r {
                    Ok(m) if m == pose => got += 1,
                    Ok(_) => wrong += 1,
                    Err(_) => {}
                }
            }
        }
    }
    let counters = *decoder.counters();
    c.check(
        "protocol_decoder_resynchronises",
        got == 1 && wrong == 0 && counters.crc_errors + counters.decode_errors() >= 2,
        format_args!("good {got}, wrong {wrong}, counters {counters:?}"),
    );
}

// ------------------------------------------------------------------------------ firmware glue

fn firmware_modules(c: &mut Checks) {
    use omniadrc_core::wheel_speed::{WheelSpeedGains, WheelSpeedLoop};
    // Open loop: duty = ff · ω*, clamped.
    let mut open = WheelSpeedLoop::new(WheelSpeedGains {
        kp: 0.0,
        ki: 0.0,
        feed_forward: 0.05,
    });
    let d = open.duties([10.0, -30.0, f32::NAN], Some([0.0; 3]), 0.005);
    c.check(
        "wheel_loop_open_loop_feed_forward",
        close(d[0], 0.5, 1e-6) && d[1] == -1.0 && d[2] == 0.0,
        format_args!("{d:?}"),
    );
    // Encoder wrap: 65530 → 4 is +10 counts.
    let mut meter = WheelSpeedLoop::new(open.gains());
    let first = meter.measure([65_530, 0, 100], 0.01, 1920.0);
    let speeds = meter
        .measure([4, 65_526, 100], 0.01, 1920.0)
        .unwrap_or([f32::NAN; 3]);
    let per_count = core::f32::consts::TAU / 1920.0 / 0.01;
    c.check(
        "wheel_loop_encoder_wraps",
        first.is_none()
            && close(speeds[0], 10.0 * per_count, 1e-4)
            && close(speeds[1], -10.0 * per_count, 1e-4)
            && speeds[2] == 0.0,
        format_args!("{speeds:?}"),
    );
    // PI on a first-order motor (τ_m = 50 ms, 20 rad/s at full duty, a constant load that
    // costs 0.1 duty): the speed converges to the set-point, the duty stays in [−1, 1].
    let mut pi = WheelSpeedLoop::new(WheelSpeedGains {
        kp: 0.05,
        ki: 0.5,
        feed_forward: 0.05,
    });
    let dt = 0.005f32;
    let mut w = [0.0f32; 3];
    let target = [12.0f32, -8.0, 0.0];
    let mut in_range = true;
    for _ in 0..2000 {
        let duty = pi.duties(target, Some(w), dt);
        in_range &= duty.iter().all(|v| (-1.0..=1.0).contains(v));
        for i in 0..3 {
            w[i] += dt / 0.05 * (20.0 * duty[i] - 2.0 - w[i]);
        }
    }
    let err = (0..3).fold(0.0f32, |m, i| m.max(libm::fabsf(w[i] - target[i])));
    c.check(
        "wheel_loop_pi_converges",
        err <= 1e-3 && in_range,
        format_args!("speeds {w:?}, target {target:?}"),
    );
}

/// Largest stack depth the checks reached: cortex-m-rt paints the stack (`paint-stack`) with
/// 0xCCCC_CCCC at reset; the first unpainted word from the bottom is the high-water mark.
fn stack_high_water() -> usize {
    ActiveBoard::stack_used().unwrap_or(0)
}

#[entry]
fn main() -> ! {
    let mut board = ActiveBoard::init();
    board.console("core_tests: on-chip checks of omniadrc-core\n");
    let mut c = Checks {
        passed: 0,
        failed: 0,
    };
    fpu(&mut c);
    libm_identities(&mut c);
    angles(&mut c);
    kinematics(&mut c);
    delay_line(&mut c);
    observer(&mut c);
    predictor(&mut c);
    stability(&mut c);
    controller(&mut c);
    protocol(&mut c);
    firmware_modules(&mut c);
    let mut out = semihosting::Console;
    let _ = writeln!(out, "stack used: {} bytes", stack_high_water());
    let _ = writeln!(out, "{} passed, {} failed", c.passed, c.failed);
    ActiveBoard::exit(u32::from(c.failed != 0))
}
