//! The supervisor's rules, each checked on a simulated board whose clock the test sets: what
//! the board sends (decoded frames) and what its motors get are the observations, never the
//! supervisor's private state. Test names say which rule each one checks.

use super::*;
use crate::protocol::{
    controller_code, discretization_code, encode_host, encode_host_signed, FrameDecoder, HostAuth,
    PoseSample, MAX_PAYLOAD,
};
use proptest::prelude::*;
use std::vec::Vec;

/// The pre-shared key of the simulated board and its host.
const TEST_KEY: [u8; 32] = [0x5A; 32];

/// Sample time of the test configuration, s.
const TS_US: u64 = 5_000;

/// A board whose timer the test sets. `HOST_TIME`: the emulator's clock rule
/// ([`SafetyClock::HostTime`]) instead of the board's own timer.
#[derive(Default)]
struct SimBoard<const HOST_TIME: bool> {
    now_us: u64,
    motors: MemoryMotors,
    sent: Vec<u8>,
    fault: Option<BoardFault>,
    /// The key sector (None: [`TEST_KEY`]).
    key: Option<LinkKey>,
    /// The wheel encoders' counters (None: a board without encoders).
    encoders: Option<[u16; 3]>,
}

impl<const HOST_TIME: bool> Clock for SimBoard<HOST_TIME> {
    const SAFETY_CLOCK: SafetyClock = if HOST_TIME {
        SafetyClock::HostTime
    } else {
        SafetyClock::BoardTimer
    };
    fn micros(&self) -> u64 {
        self.now_us
    }
    fn ticks(&self) -> u64 {
        self.now_us * 168
    }
    fn step_cost(ticks: u64) -> u32 {
        ticks as u32
    }
}

impl<const HOST_TIME: bool> Motors for SimBoard<HOST_TIME> {
    type Driver = MemoryMotors;
    const ENCODER_COUNTS_PER_REV: u32 = 1920;
    fn motors(&mut self) -> &mut MemoryMotors {
        &mut self.motors
    }
    fn encoder_counts(&mut self) -> Option<[u16; 3]> {
        self.encoders
    }
}

impl<const HOST_TIME: bool> LinkOut for SimBoard<HOST_TIME> {
    fn link_write(&mut self, bytes: &[u8]) -> usize {
        self.sent.extend_from_slice(bytes);
        bytes.len()
    }
    fn link_errors(&self) -> LinkErrors {
        LinkErrors::default()
    }
}

impl<const HOST_TIME: bool> BoardIo for SimBoard<HOST_TIME> {
    const EMULATED: bool = HOST_TIME;
    fn fault(&self) -> Option<BoardFault> {
        self.fault
    }
    fn reset_by_watchdog(&self) -> bool {
        false
    }
    fn boot_nonce(&mut self) -> u64 {
        0x5EED_0000_0000_0001
    }
    fn link_key(&self) -> LinkKey {
        self.key.unwrap_or(LinkKey::Key(TEST_KEY))
    }
}

fn config() -> BoardConfig {
    BoardConfig {
        delay_samples: 40,
        extended_states: 3,
        discretization: discretization_code::EXACT,
        controller: controller_code::PREDICTIVE_ADRC,
        predictor_stages: 0,
        sample_time: 0.005,
        damping: 1.5,
        natural_frequency: 5.0,
        extra_pole: 130.0,
        tracking_gain: [1.5; 3],
        max_vx: 0.4,
        max_vy: 0.4,
        max_w: 3.5,
        max_wheel_speed: 0.0,
        wheel_radius: 0.05,
        base_radius: 0.15,
        wheel_angle: core::f32::consts::FRAC_PI_6,
        speed_kp: 0.0,
        speed_ki: 0.0,
        speed_ff: 0.05,
        telemetry_divider: 1,
        delay_estimation: None,
        stage_gain: crate::controller::DEFAULT_STAGE_GAIN,
        predictor: crate::predictor::PredictorSettings::taylor(),
        error_prediction: crate::controller::ErrorPrediction::Exponential,
        blend_start: None,
        command_filter: 0.0,
    }
}

/// A supervisor, its board, and the host's side of the link.
struct Rig<const HOST_TIME: bool> {
    sup: Supervisor,
    board: SimBoard<HOST_TIME>,
    decoder: FrameDecoder<MAX_PAYLOAD>,
    /// The host's signing state (its session key after a verified `SessionReply`).
    host: HostAuth,
    seq: u32,
    cmd_seq: u16,
    hb_seq: u32,
    /// The host's clock (pose and heartbeat timestamps), µs.
    host_us: u64,
}

impl<const HOST_TIME: bool> Rig<HOST_TIME> {
    fn new() -> Self {
        Self::with_key(None)
    }

    /// A rig whose board has the key sector `key` (None: [`TEST_KEY`]); the host signs with
    /// [`TEST_KEY`].
    fn with_key(key: Option<LinkKey>) -> Self {
        let mut rig = Rig {
            sup: Supervisor::new(),
            board: SimBoard {
                key,
                ..SimBoard::default()
            },
            decoder: FrameDecoder::new(),
            host: HostAuth::new(&TEST_KEY),
            seq: 0,
            cmd_seq: 0,
            hb_seq: 0,
            host_us: 1_000_000,
        };
        rig.sup.start(&mut rig.board);
        if key.is_none() {
            assert_eq!(rig.hello(0xABCD), (true, AckReason::Ok));
        }
        rig
    }

    /// `Hello` with `host_nonce`: (accepted, reason) of the board's reply.
    fn hello(&mut self, host_nonce: u64) -> (bool, AckReason) {
        let out = self.send(&HostMessage::Hello {
            host_nonce,
            virtual_time: HOST_TIME,
        });
        match out.as_slice() {
            [BoardMessage::SessionReply {
                host_nonce: n,
                boot_nonce,
                accepted,
                reason,
                ..
            }] => {
                assert_eq!((*n, *boot_nonce), (host_nonce, 0x5EED_0000_0000_0001));
                (*accepted, *reason)
            }
            other => panic!("one SessionReply expected, got {other:?}"),
        }
    }

    /// The board's `StatusReport`.
    fn status_report(&mut self) -> BoardStatus {
        match self
            .send(&HostMessage::StatusRequest { seq: 42 })
            .as_slice()
        {
            [BoardMessage::StatusReport(st)] => {
                assert_eq!(st.seq, 42);
                *st
            }
            other => panic!("one StatusReport expected, got {other:?}"),
        }
    }

    /// Sends `message` and runs one main-loop pass; returns what the board sent.
    /// Signed by the rig's host; a `SessionReply` that comes back is taken by it.
    fn send(&mut self, message: &HostMessage) -> Vec<BoardMessage> {
        let frame = self.signed(message);
        let out = self.send_raw(&frame);
        for m in &out {
            if matches!(m, BoardMessage::SessionReply { accepted: true, .. }) {
                self.host
                    .accept_reply(m)
                    .expect("the board's reply verifies");
            }
        }
        out
    }

    /// `message` as a frame signed by the rig's host (its next counter).
    fn signed(&mut self, message: &HostMessage) -> Vec<u8> {
        let mut frame = [0u8; MAX_FRAME];
        let n = encode_host_signed(message, &mut self.host, &mut frame).unwrap();
        frame[..n].to_vec()
    }

    /// Feeds raw frame bytes and runs one main-loop pass; returns what the board sent.
    fn send_raw(&mut self, frame: &[u8]) -> Vec<BoardMessage> {
        for &b in frame {
            self.sup.receive(&mut self.board, b);
        }
        self.sup.update(&mut self.board);
        self.take()
    }

    fn take(&mut self) -> Vec<BoardMessage> {
        let bytes = core::mem::take(&mut self.board.sent);
        self.decoder
            .board_messages(&bytes)
            .map(|m| m.expect("the board sends only valid frames"))
            .collect()
    }

    /// Moves both clocks on by `dt_us` (host and board time) and runs one main-loop pass.
    fn wait(&mut self, dt_us: u64) -> Vec<BoardMessage> {
        self.host_us += dt_us;
        self.board.now_us += dt_us;
        self.sup.update(&mut self.board);
        self.take()
    }

    /// A pose `dt_us` after the previous one (both clocks move on).
    fn pose(&mut self, dt_us: u64, valid: bool) -> Vec<BoardMessage> {
        self.host_us += dt_us;
        self.board.now_us += dt_us;
        self.seq += 1;
        self.send(&HostMessage::Pose(PoseSample {
            seq: self.seq,
            host_time_us: self.host_us,
            x: 0.5,
            y: 0.0,
            psi: 0.0,
            valid,
        }))
    }

    /// A heartbeat carrying the host's clock `dt_us` later; the board's timer does not move.
    fn heartbeat(&mut self, dt_us: u64) -> Vec<BoardMessage> {
        self.host_us += dt_us;
        self.hb_seq += 1;
        self.send(&HostMessage::Heartbeat {
            seq: self.hb_seq,
            host_time_us: self.host_us,
        })
    }

    fn command(&mut self, make: impl Fn(u16) -> HostMessage) -> AckReason {
        self.cmd_seq += 1;
        let out = self.send(&make(self.cmd_seq));
        ack_of(&out, self.cmd_seq)
    }

    fn arm_and_run(&mut self) {
        self.arm_and_run_with(config());
    }

    /// Configures the board with `config`, arms it and runs the paper's experiment for ten
    /// steps.
    fn arm_and_run_with(&mut self, config: BoardConfig) {
        assert_eq!(
            self.command(|cmd_seq| HostMessage::SetConfig { cmd_seq, config }),
            AckReason::Ok
        );
        self.pose(TS_US, true);
        assert_eq!(
            self.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
            AckReason::Ok
        );
        assert_eq!(
            self.command(|cmd_seq| HostMessage::StartTrajectory {
                cmd_seq,
                start_time_us: 0,
                kind: TrajectoryKind::PaperExperiment,
                initial_estimate: Some([0.5, 0.0, 0.0]),
            }),
            AckReason::Ok
        );
        for _ in 0..10 {
            let t = telemetry(&self.pose(TS_US, true));
            assert!(t[0].state_flags & state_flags::RUNNING != 0);
        }
    }
}

fn ack_of(out: &[BoardMessage], cmd_seq: u16) -> AckReason {
    let acks: Vec<_> = out
        .iter()
        .filter_map(|m| match m {
            BoardMessage::Ack {
                cmd_seq: s,
                accepted,
                reason,
            } if *s == cmd_seq => Some((*accepted, *reason)),
            _ => None,
        })
        .collect();
    assert_eq!(
        acks.len(),
        1,
        "exactly one ack for cmd_seq {cmd_seq}: {out:?}"
    );
    assert_eq!(acks[0].0, acks[0].1 == AckReason::Ok);
    acks[0].1
}

fn telemetry(out: &[BoardMessage]) -> Vec<Telemetry> {
    out.iter()
        .filter_map(|m| match m {
            BoardMessage::Telemetry(t) => Some(*t),
            _ => None,
        })
        .collect()
}

fn reports(out: &[BoardMessage]) -> Vec<Telemetry> {
    telemetry(out)
        .into_iter()
        .filter(|t| t.state_flags & state_flags::SAFETY_REPORT != 0)
        .collect()
}

const ARMED: u16 = state_flags::ARMED;
const RUNNING: u16 = state_flags::RUNNING;
const ZERO: u16 = state_flags::ZERO_COMMAND;
const LOST: u16 = state_flags::LINK_LOST_DISARMED;

#[test]
fn rule_commands_need_a_session_except_disarm() {
    let mut rig = Rig::<false>::new();
    rig.sup = Supervisor::new();
    rig.sup.start(&mut rig.board);
    rig.host = HostAuth::new(&TEST_KEY);
    // Without a session there is no session key: such frames are refused unanswered and
    // counted; only Disarm is taken under the static key.
    for m in [
        HostMessage::SetConfig {
            cmd_seq: 1,
            config: config(),
        },
        HostMessage::Arm { cmd_seq: 2 },
    ] {
        assert_eq!(rig.send(&m), []);
    }
    assert_eq!(rig.status_report().counters.unauthenticated_frames, 2);
    rig.cmd_seq = 2;
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Disarm { cmd_seq }),
        AckReason::Ok
    );
    assert_eq!(rig.status_report().session_nonce, 0);
    assert_eq!(rig.hello(7), (true, AckReason::Ok));
    assert_eq!(rig.status_report().session_nonce, 7);
    assert_eq!(rig.hello(0), (false, AckReason::BadField));
}

#[test]
fn rule_a_new_session_is_accepted_only_while_disarmed() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    // Another host cannot take over a moving robot; the current one may say hello again.
    assert_eq!(rig.hello(0x1111), (false, AckReason::SessionBusy));
    assert_eq!(rig.hello(0xABCD), (true, AckReason::Ok));
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(
        t[0].state_flags & (ARMED | RUNNING),
        ARMED | RUNNING,
        "nothing reset"
    );
    // Once the old host is gone, the 150 ms rule disarms the board; then a new host may.
    rig.wait(150_000);
    assert_eq!(rig.hello(0x1111), (true, AckReason::Ok));
    let st = rig.status_report();
    assert_eq!((st.session_nonce, st.sessions), (0x1111, 2));
    assert_eq!(
        st.state_flags & (ARMED | state_flags::CONFIGURED),
        0,
        "config forgotten"
    );
    // The new host numbers its poses from 1 again, with its own clock: they are used.
    rig.seq = 0;
    rig.host_us = 0;
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].pose_seq, 1);
    assert_eq!(t[0].counters.stale_poses, 0);
    rig.arm_and_run();
}

#[test]
fn rule_a_host_clock_that_goes_back_after_arm_is_a_lost_link_on_the_emulator() {
    // Same session: Arm resets the pose gate, so the next pose is taken whatever its time.
    // Stamped as the last one (a host that repeats its clock), it is an ordinary pose; stamped
    // far behind (a host whose clock went back), the emulator's clock restarts from it and
    // the link counts as lost: disarmed at once, not kept armed on the old clock.
    let mut rig = Rig::<true>::new();
    rig.arm_and_run();
    let rearm = |rig: &mut Rig<true>| {
        assert_eq!(
            rig.command(|cmd_seq| HostMessage::Disarm { cmd_seq }),
            AckReason::Ok
        );
        rig.pose(TS_US, true);
        assert_eq!(
            rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
            AckReason::Ok
        );
    };
    rearm(&mut rig);
    let out = rig.pose(0, true);
    assert!(reports(&out).is_empty(), "{out:?}");
    assert_ne!(rig.status_report().state_flags & ARMED, 0, "the same time");
    rearm(&mut rig);
    assert!(rig.host_us > 50_000);
    rig.host_us = 1_000;
    rig.pose(TS_US, true);
    let st = rig.status_report();
    assert_eq!(st.state_flags & (ARMED | LOST), LOST, "an earlier time");
    assert!(!rig.board.motors.is_enabled());
}

#[test]
fn rule_a_new_session_restarts_the_host_clock_on_the_emulator() {
    let mut rig = Rig::<true>::new();
    rig.arm_and_run();
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Disarm { cmd_seq }),
        AckReason::Ok
    );
    assert_eq!(rig.hello(0x2222), (true, AckReason::Ok));
    rig.seq = 0;
    rig.host_us = 10_000; // far behind the old host's clock
    rig.arm_and_run();
    // and its rules run on the new clock: 48 ms of silence on it zero the command
    let r: Vec<_> = (0..48)
        .flat_map(|_| reports(&rig.heartbeat(1_000)))
        .collect();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].step_cost, 48_000);
}

#[test]
fn rule_a_reused_cmd_seq_with_other_content_is_refused() {
    let mut rig = Rig::<false>::new();
    rig.command(|cmd_seq| HostMessage::SetConfig {
        cmd_seq,
        config: config(),
    });
    rig.pose(TS_US, true);
    let seq = rig.cmd_seq + 1;
    assert_eq!(
        ack_of(&rig.send(&HostMessage::Arm { cmd_seq: seq }), seq),
        AckReason::Ok
    );
    // Disarm with Arm's cmd_seq: refused, not answered with Arm's ok, and not executed.
    let out = rig.send(&HostMessage::Disarm { cmd_seq: seq });
    assert_eq!(ack_of(&out, seq), AckReason::CmdSeqReused);
    assert!(rig.board.motors.is_enabled());
    // Arm again with its own cmd_seq: the same ack (a retry), still armed.
    assert_eq!(
        ack_of(&rig.send(&HostMessage::Arm { cmd_seq: seq }), seq),
        AckReason::Ok
    );
}

#[test]
fn rule_an_absurd_seq_does_not_lock_the_board() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let out = rig.send(&HostMessage::Pose(PoseSample {
        seq: 0xFFFF_FFFE,
        host_time_us: rig.host_us + TS_US,
        x: 0.5,
        y: 0.0,
        psi: 0.0,
        valid: true,
    }));
    assert!(telemetry(&out).is_empty(), "not used, not answered");
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t[0].state_flags & (ARMED | RUNNING), ARMED | RUNNING);
    assert_eq!(t[0].counters.rejected_poses, 1);
}

#[test]
fn status_reports_the_last_safety_event_and_changes_nothing() {
    let mut rig = Rig::<false>::new();
    let st = rig.status_report();
    assert_eq!(st.last_safety_event, None);
    rig.arm_and_run();
    let before = rig.status_report();
    assert_eq!(before.state_flags & (ARMED | RUNNING), ARMED | RUNNING);
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t[0].step, 10, "the status request ran no step");
    rig.wait(48_000);
    assert_eq!(
        rig.status_report().last_safety_event,
        Some(SafetyEvent {
            kind: SafetyEventKind::ZeroCommand,
            since_valid_us: 48_000
        })
    );
    rig.wait(100_000);
    assert_eq!(
        rig.status_report().last_safety_event,
        Some(SafetyEvent {
            kind: SafetyEventKind::Disarm,
            since_valid_us: 148_000
        })
    );
}

#[test]
fn rule_nothing_moves_before_arm_and_start() {
    let mut rig = Rig::<false>::new();
    assert!(!rig.board.motors.is_enabled());
    rig.command(|cmd_seq| HostMessage::SetConfig {
        cmd_seq,
        config: config(),
    });
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].state_flags & (ARMED | RUNNING), 0);
    assert_eq!(t[0].applied, [0.0; 3]);
    assert!(!rig.board.motors.is_enabled() && rig.board.motors.duties() == [0.0; 3]);
}

#[test]
fn rule_arm_needs_configuration_fresh_pose_and_no_fault() {
    let mut rig = Rig::<false>::new();
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::NotConfigured
    );
    rig.command(|cmd_seq| HostMessage::SetConfig {
        cmd_seq,
        config: config(),
    });
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::LinkDown
    );
    rig.pose(TS_US, true);
    rig.wait(48_000);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::LinkDown,
        "a pose 48 ms old is outside the 50 ms window (2 ms lead)"
    );
    rig.pose(TS_US, true);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::Ok
    );
    assert!(rig.board.motors.is_enabled());

    let mut faulty = Rig::<false>::new();
    faulty.board.fault = Some(BoardFault::ClockSetup);
    faulty.sup.start(&mut faulty.board);
    // A restart forgets the session key: a new session.
    assert_eq!(faulty.hello(0xABCE), (true, AckReason::Ok));
    faulty.command(|cmd_seq| HostMessage::SetConfig {
        cmd_seq,
        config: config(),
    });
    faulty.pose(TS_US, true);
    assert_eq!(
        faulty.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::Fault
    );
}

#[test]
fn rule_running_drives_the_motors_from_the_controller() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    // The applied command is U(t − τ): zero until the 40-sample delay line has filled.
    for _ in 0..40 {
        rig.pose(TS_US, true);
    }
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t[0].state_flags & (ARMED | RUNNING | ZERO), ARMED | RUNNING);
    assert_eq!(t[0].step, 50);
    assert!(t[0].applied.iter().any(|a| *a != 0.0));
    // The open-loop wheel loop: duty = speed_ff · wheel speed of the applied command.
    let expected = t[0].wheel_speeds.map(|w| clamp_duty(0.05 * w));
    assert_eq!(rig.board.motors.duties(), expected);
    assert!(rig.board.motors.duties().iter().any(|d| *d != 0.0));
}

#[test]
fn rule_the_wheel_loop_measures_speed_over_the_boards_own_step() {
    // Encoders that turn 10 counts per 5 ms step: 10 / 1920 rev in 5 ms = 6.545 rad/s on
    // every wheel. With a proportional wheel loop the duty is ff·ω* + kp·(ω* − 6.545), ω* the
    // set-point of the applied command (the telemetry's wheel speeds).
    let mut rig = Rig::<false>::new();
    rig.board.encoders = Some([0; 3]);
    let mut c = config();
    c.speed_kp = 0.01;
    rig.arm_and_run_with(c);
    let turn = |rig: &mut Rig<false>| {
        let e = rig.board.encoders.as_mut().unwrap();
        *e = e.map(|n| n.wrapping_add(10));
    };
    let measured = 10.0 / 1920.0 * core::f32::consts::TAU / 0.005;
    let mut checked = 0;
    for _ in 0..60 {
        turn(&mut rig);
        let t = telemetry(&rig.pose(TS_US, true));
        if t[0].applied.iter().all(|a| *a == 0.0) {
            continue;
        }
        let expected = t[0]
            .wheel_speeds
            .map(|w| clamp_duty(0.05 * w + 0.01 * (w - measured)));
        let duties = rig.board.motors.duties();
        for (d, e) in duties.iter().zip(expected) {
            assert!((d - e).abs() < 1e-5, "{duties:?} {expected:?}");
        }
        checked += 1;
    }
    assert!(checked > 10, "{checked}");
}

#[test]
fn rule_zero_command_after_50ms_of_link_silence_then_disarm_at_150ms() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let mut zero_at = None;
    let mut disarm_at = None;
    for ms in 1..=200u64 {
        for r in reports(&rig.wait(1_000)) {
            if r.state_flags & ARMED != 0 && r.state_flags & ZERO != 0 {
                assert!(zero_at.is_none(), "one zero-command report");
                zero_at = Some((ms, r.step_cost));
                assert_eq!(rig.board.motors.duties(), [0.0; 3]);
                assert!(rig.board.motors.is_enabled());
            }
            if r.state_flags & ARMED == 0 {
                assert!(disarm_at.is_none(), "one disarm report");
                disarm_at = Some((ms, r.step_cost));
                assert!(r.state_flags & LOST != 0 && r.state_flags & RUNNING == 0);
                assert!(!rig.board.motors.is_enabled());
            }
        }
    }
    assert_eq!(zero_at, Some((48, 48_000)));
    assert_eq!(disarm_at, Some((148, 148_000)));
    // Poses that come back are answered, disarmed, and never move the motors.
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t[0].state_flags & (ARMED | RUNNING | LOST), LOST);
    assert!(!rig.board.motors.is_enabled());
}

#[test]
fn rule_occlusion_ridden_through_100ms_then_zero_then_disarm() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let mut flags = Vec::new();
    for _ in 0..32 {
        let t = telemetry(&rig.pose(TS_US, false));
        flags.push(t[0].state_flags);
    }
    // 5 … 100 ms after the last measured pose: ridden through on the observer.
    for f in &flags[..20] {
        assert_eq!(
            f & (ARMED | RUNNING | ZERO | state_flags::OCCLUDED),
            ARMED | RUNNING | state_flags::OCCLUDED
        );
    }
    // > 100 ms: zero command; 150 ms: disarmed.
    assert!(flags[20..29]
        .iter()
        .all(|f| f & ZERO != 0 && f & ARMED != 0));
    assert!(
        flags[29] & ARMED == 0 && flags[29] & LOST != 0,
        "{:#x}",
        flags[29]
    );
}

#[test]
fn rule_pose_after_a_150ms_gap_finds_the_board_disarmed_and_is_not_used() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    // The gap on the board's own clock, with nothing in between (no main-loop pass).
    rig.board.now_us += 200_000;
    rig.host_us += 200_000;
    let t = telemetry(&rig.pose(TS_US, true));
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].state_flags & (ARMED | RUNNING | LOST), LOST);
    assert_eq!(t[0].applied, [0.0; 3]);
    assert!(!rig.board.motors.is_enabled());
}

#[test]
fn rule_repeated_cmd_seq_gets_the_same_ack_and_is_not_executed_again() {
    let mut rig = Rig::<false>::new();
    rig.command(|cmd_seq| HostMessage::SetConfig {
        cmd_seq,
        config: config(),
    });
    rig.pose(TS_US, true);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::Ok
    );
    let again = rig.send(&HostMessage::Arm {
        cmd_seq: rig.cmd_seq,
    });
    assert_eq!(
        ack_of(&again, rig.cmd_seq),
        AckReason::Ok,
        "not AlreadyArmed"
    );
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::AlreadyArmed
    );
}

#[test]
fn rule_set_config_refused_while_running_and_stop_needs_a_run() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::SetConfig {
            cmd_seq,
            config: config()
        }),
        AckReason::Busy
    );
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Stop { cmd_seq }),
        AckReason::Ok
    );
    assert_eq!(rig.board.motors.duties(), [0.0; 3]);
    assert!(rig.board.motors.is_enabled(), "stop keeps the board armed");
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Stop { cmd_seq }),
        AckReason::NotRunning
    );
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Disarm { cmd_seq }),
        AckReason::Ok
    );
    assert!(!rig.board.motors.is_enabled());
}

#[test]
fn rule_stale_and_invalid_poses_are_counted_and_never_used() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let before = telemetry(&rig.pose(TS_US, true))[0];
    // The same seq again, then a non-finite pose: no answer, counted.
    let dup = rig.send(&HostMessage::Pose(PoseSample {
        seq: rig.seq,
        host_time_us: rig.host_us + TS_US,
        x: 9.0,
        y: 9.0,
        psi: 0.0,
        valid: true,
    }));
    assert!(telemetry(&dup).is_empty());
    rig.seq += 1;
    let nan = rig.send(&HostMessage::Pose(PoseSample {
        seq: rig.seq,
        host_time_us: rig.host_us + TS_US,
        x: f32::NAN,
        y: 0.0,
        psi: 0.0,
        valid: true,
    }));
    assert!(telemetry(&nan).is_empty());
    let after = telemetry(&rig.pose(TS_US, true))[0];
    assert_eq!(after.counters.stale_poses, before.counters.stale_poses + 1);
    assert_eq!(
        after.counters.rejected_poses,
        before.counters.rejected_poses + 1
    );
    assert_eq!(after.step, before.step + 1, "neither bad pose ran a step");
}

#[test]
fn rule_time_grid_a_lost_frame_does_not_shift_the_reference() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let before = telemetry(&rig.pose(TS_US, true))[0];
    let after = telemetry(&rig.pose(3 * TS_US, true))[0];
    assert_eq!(after.step, before.step + 3);
}

#[test]
fn rule_host_clock_heartbeats_carry_time_and_reports_precede_the_echo() {
    let mut rig = Rig::<true>::new();
    rig.arm_and_run();
    let mut order = Vec::new();
    for _ in 0..160 {
        for m in rig.heartbeat(1_000) {
            match m {
                BoardMessage::Telemetry(t) if t.state_flags & state_flags::SAFETY_REPORT != 0 => {
                    order.push(("report", t.step_cost, t.state_flags));
                }
                BoardMessage::HeartbeatEcho { state_flags, .. } => {
                    order.push(("echo", 0, state_flags));
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    let reports: Vec<_> = order
        .iter()
        .enumerate()
        .filter(|(_, o)| o.0 == "report")
        .collect();
    assert_eq!(reports.len(), 2);
    assert_eq!(reports[0].1 .1, 48_000);
    assert_eq!(reports[1].1 .1, 148_000);
    // The echo right after each report already shows its state.
    let (i0, i1) = (reports[0].0, reports[1].0);
    assert_eq!(order[i0 + 1].0, "echo");
    assert_eq!(order[i0 + 1].2 & (ARMED | ZERO), ARMED | ZERO);
    assert_eq!(order[i1 + 1].0, "echo");
    assert_eq!(order[i1 + 1].2 & ARMED, 0);
}

#[test]
fn rule_host_clock_does_not_run_on_while_the_host_stalls() {
    let mut rig = Rig::<true>::new();
    rig.arm_and_run();
    // The host stalls 900 ms of board time between two poses 5 ms apart in its own time.
    rig.board.now_us += 900_000;
    assert!(reports(&rig.wait(0)).is_empty());
    rig.host_us += TS_US;
    rig.seq += 1;
    let t = telemetry(&rig.send(&HostMessage::Pose(PoseSample {
        seq: rig.seq,
        host_time_us: rig.host_us,
        x: 0.5,
        y: 0.0,
        psi: 0.0,
        valid: true,
    })));
    assert_eq!(t[0].state_flags & (ARMED | RUNNING | ZERO), ARMED | RUNNING);
}

#[test]
fn rule_host_clock_backstop_disarms_a_silent_virtual_time_host() {
    let mut rig = Rig::<true>::new();
    rig.arm_and_run();
    rig.board.now_us += HOST_SILENCE_BACKSTOP_US - 1_000;
    assert!(
        reports(&rig.wait(0)).is_empty(),
        "still within the backstop"
    );
    rig.board.now_us += 1_000;
    let r = reports(&rig.wait(0));
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].state_flags & (ARMED | LOST), LOST);
    assert!(u64::from(r[0].step_cost) >= HOST_SILENCE_BACKSTOP_US);
    assert!(!rig.board.motors.is_enabled());
}

#[test]
fn rule_host_clock_in_a_real_time_session_runs_on_like_a_board_timer() {
    let mut rig = Rig::<true>::new();
    assert_eq!(
        rig.send(&HostMessage::Hello {
            host_nonce: 0xABCD,
            virtual_time: false
        })
        .len(),
        1
    );
    // A fresh session with real-time stamps (the same nonce: nothing reset, so open anew).
    rig.sup = Supervisor::new();
    rig.sup.start(&mut rig.board);
    rig.send(&HostMessage::Hello {
        host_nonce: 0x9999,
        virtual_time: false,
    });
    rig.arm_and_run();
    // The host dies: no frame at all; the emulator's own time judges, as a board's timer.
    let mut disarm_at = None;
    for ms in 1..=200u64 {
        rig.board.now_us += 1_000;
        if reports(&rig.wait(0))
            .iter()
            .any(|r| r.state_flags & ARMED == 0)
        {
            disarm_at.get_or_insert(ms);
        }
    }
    assert_eq!(disarm_at, Some(148));
}

#[test]
fn rule_board_timer_ignores_the_time_in_heartbeats() {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let out = rig.heartbeat(1_000_000);
    assert!(reports(&out).is_empty());
    assert!(
        matches!(out.as_slice(), [BoardMessage::HeartbeatEcho { state_flags, .. }]
        if state_flags & (ARMED | RUNNING | ZERO) == ARMED | RUNNING)
    );
}

#[test]
fn leds_show_link_armed_fault_and_heartbeat() {
    let mut rig = Rig::<false>::new();
    assert_eq!(rig.sup.leds(0), Leds::default());
    assert!(rig.sup.leds(HEARTBEAT_HALF_PERIOD_US).heartbeat);
    rig.arm_and_run();
    let leds = rig.sup.leds(0);
    assert!(leds.link_ok && leds.armed && !leds.fault);
    rig.wait(150_000);
    let leds = rig.sup.leds(0);
    assert!(!leds.link_ok && !leds.armed && leds.fault);
}

/// One thing a host (or a stranger on the link) may do.
#[derive(Clone, Debug)]
enum Action {
    Pose {
        dt_ms: u8,
        valid: bool,
        seq_step: i8,
    },
    Heartbeat {
        dt_ms: u8,
    },
    Wait {
        dt_ms: u8,
    },
    Arm,
    Disarm,
    Start,
    Stop,
    Configure,
}

fn action() -> impl Strategy<Value = Action> {
    prop_oneof![
        6 => (0u8..20, any::<bool>(), -1i8..3).prop_map(|(dt_ms, valid, seq_step)| Action::Pose { dt_ms, valid, seq_step }),
        1 => (0u8..200).prop_map(|dt_ms| Action::Heartbeat { dt_ms }),
        1 => (0u8..200).prop_map(|dt_ms| Action::Wait { dt_ms }),
        1 => Just(Action::Arm),
        1 => Just(Action::Disarm),
        1 => Just(Action::Start),
        1 => Just(Action::Stop),
        1 => Just(Action::Configure),
    ]
}

fn check_invariants<const H: bool>(
    rig: &mut Rig<H>,
    actions: &[Action],
) -> Result<(), TestCaseError> {
    let mut armed_by_ack = false;
    for a in actions {
        let out = match *a {
            Action::Pose {
                dt_ms,
                valid,
                seq_step,
            } => {
                rig.host_us += u64::from(dt_ms) * 1_000;
                rig.board.now_us += u64::from(dt_ms) * 1_000;
                rig.seq = rig.seq.wrapping_add_signed(i32::from(seq_step));
                rig.send(&HostMessage::Pose(PoseSample {
                    seq: rig.seq,
                    host_time_us: rig.host_us,
                    x: 0.5,
                    y: 0.0,
                    psi: 0.0,
                    valid,
                }))
            }
            Action::Heartbeat { dt_ms } => rig.heartbeat(u64::from(dt_ms) * 1_000),
            Action::Wait { dt_ms } => rig.wait(u64::from(dt_ms) * 1_000),
            Action::Arm => {
                let r = rig.command(|cmd_seq| HostMessage::Arm { cmd_seq });
                armed_by_ack |= r == AckReason::Ok;
                Vec::new()
            }
            Action::Disarm => {
                rig.command(|cmd_seq| HostMessage::Disarm { cmd_seq });
                Vec::new()
            }
            Action::Start => {
                rig.command(|cmd_seq| HostMessage::StartTrajectory {
                    cmd_seq,
                    start_time_us: 0,
                    kind: TrajectoryKind::PaperExperiment,
                    initial_estimate: None,
                });
                Vec::new()
            }
            Action::Stop => {
                rig.command(|cmd_seq| HostMessage::Stop { cmd_seq });
                Vec::new()
            }
            Action::Configure => {
                rig.command(|cmd_seq| HostMessage::SetConfig {
                    cmd_seq,
                    config: config(),
                });
                Vec::new()
            }
        };
        let status = rig.sup.status();
        // Motors enabled exactly while armed; never armed without an accepted Arm.
        prop_assert_eq!(rig.board.motors.is_enabled(), status.armed);
        prop_assert!(!status.armed || armed_by_ack);
        // Nothing turns unless a trajectory runs.
        if !status.running {
            prop_assert_eq!(rig.board.motors.duties(), [0.0; 3]);
        }
        for t in telemetry(&out) {
            if t.state_flags & ZERO != 0 {
                prop_assert_eq!(t.applied, [0.0; 3]);
            }
            if t.state_flags & ARMED == 0 {
                prop_assert_eq!(t.state_flags & RUNNING, 0);
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Whatever arrives, in whatever order and timing: the motors are enabled exactly while
    /// armed, nothing turns unless running, and a zero command is zero.
    #[test]
    fn rule_invariants_hold_for_any_sequence_on_the_board_timer(actions in prop::collection::vec(action(), 1..120)) {
        check_invariants(&mut Rig::<false>::new(), &actions)?;
    }

    #[test]
    fn rule_invariants_hold_for_any_sequence_on_the_host_clock(actions in prop::collection::vec(action(), 1..120)) {
        check_invariants(&mut Rig::<true>::new(), &actions)?;
    }
}

/// Poses stamped every 5 ms by the host but delivered every 5 ms × `num / den` of board time
/// (`num > den`: a link that drains slower than the source, the backlog grows; or a board clock
/// that runs fast).
fn backed_up_link(num: u64, den: u64, poses: u64) -> (Vec<Telemetry>, Vec<Telemetry>) {
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let mut answers = Vec::new();
    let mut safety = Vec::new();
    for k in 0..poses {
        rig.host_us += TS_US;
        rig.board.now_us += (k + 1) * TS_US * num / den - k * TS_US * num / den;
        rig.seq += 1;
        let out = rig.send(&HostMessage::Pose(PoseSample {
            seq: rig.seq,
            host_time_us: rig.host_us,
            x: 0.5,
            y: 0.0,
            psi: 0.0,
            valid: true,
        }));
        for t in telemetry(&out) {
            if t.state_flags & state_flags::SAFETY_REPORT != 0 {
                safety.push(t);
            } else {
                answers.push(t);
            }
        }
    }
    (answers, safety)
}

#[test]
fn rule_a_backed_up_link_is_a_lost_link_once_latency_grew_50ms() {
    // 200 Hz stamps drained at 180 Hz: the latency grows 0.56 ms per pose, past 50 ms after
    // about 90 poses (0.5 s); then the poses are stale, and the board zeroes and disarms.
    let (answers, safety) = backed_up_link(200, 180, 3_600);
    let kinds: Vec<_> = safety
        .iter()
        .map(|t| t.state_flags & (ARMED | ZERO))
        .collect();
    assert_eq!(
        kinds,
        vec![ARMED | ZERO, ZERO],
        "one zero report, then one disarm report"
    );
    let last_running = answers
        .iter()
        .filter(|t| t.state_flags & RUNNING != 0)
        .count();
    assert!(
        (85..=100).contains(&last_running),
        "{last_running} steps before the bound"
    );
    assert_eq!(
        answers.len(),
        last_running,
        "late poses are not answered: a lost link"
    );
}

#[test]
fn rule_a_link_at_its_own_pace_with_drift_is_not_a_backlog() {
    // The board's clock 150 ppm fast against the host's, for 400 s: 60 ms of drift, more than
    // the 50 ms bound but within the 200 ppm it allows for drift; at the same pace, no backlog.
    let (answers, safety) = backed_up_link(1_000_150, 1_000_000, 80_000);
    assert!(safety.is_empty(), "{safety:?}");
    assert!(answers
        .iter()
        .all(|t| t.state_flags & (ARMED | RUNNING) == ARMED | RUNNING));
}

#[test]
fn rule_the_latency_bound_creeps_by_the_drift_allowance() {
    // The latency rule alone (`arrives_late`, without the controller steps, so that 80,000
    // poses take milliseconds; `make mutants` runs this one instead of the test above): poses
    // stamped every 5 ms that arrive every 5 ms × (1 + drift).
    fn first_late(drift_ppm: u64, poses: u64) -> Option<u64> {
        let mut rig = Rig::<false>::new();
        for k in 0..poses {
            let host = k * TS_US;
            rig.board.now_us = 1_000 + host + host * drift_ppm / 1_000_000;
            let pose = PoseSample {
                seq: k as u32 + 1,
                host_time_us: host,
                x: 0.5,
                y: 0.0,
                psi: 0.0,
                valid: true,
            };
            if rig.sup.arrives_late(&rig.board, &pose) {
                return Some(k);
            }
        }
        None
    }
    // 150 ppm for 400 s: 60 ms of drift, more than the 50 ms bound, within the 200 ppm allowance.
    assert_eq!(first_late(150, 80_000), None);
    // 1000 ppm: the latency outgrows the allowance by 800 ppm (of the board's time), so by 50 ms
    // after 50 ms / (1000 − 200 · 1.001) ppm = 62.52 s, pose 12,504.
    let k = first_late(1_000, 20_000).expect("a drift beyond the allowance ends late");
    assert!((12_500..=12_508).contains(&k), "first late pose {k}");
}

#[test]
fn rule_the_controller_never_runs_ahead_of_the_board_clock() {
    // A source faster than 1/T_s: poses stamped and delivered every 2.5 ms. The host's stamps
    // round to every other step, and a pose whose step has run takes the next one: without the
    // bound the controller's time would run ahead of the board's twice as fast.
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let start_board = rig.board.now_us;
    let start_step = telemetry(&rig.pose(TS_US, true))[0].step;
    let mut last = start_step;
    for _ in 0..400 {
        let t = telemetry(&rig.pose(TS_US / 2, true));
        last = last.max(t[0].step);
        let elapsed_steps = (rig.board.now_us - start_board) / TS_US;
        assert!(
            u64::from(last - start_step) <= elapsed_steps + 2,
            "{last} at {elapsed_steps}"
        );
    }
    assert!(
        last - start_step >= 195,
        "the controller keeps the board's pace: {last}"
    );
}

// ---------------------------------------------------------------------------------------------
// Link authentication (protocol::auth): what the board does with frames that do not verify.

/// Configures the board and gives it a fresh pose, so that an `Arm` would be accepted.
fn ready_to_arm<const H: bool>(rig: &mut Rig<H>) {
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::SetConfig {
            cmd_seq,
            config: config()
        }),
        AckReason::Ok
    );
    rig.pose(TS_US, true);
}

#[test]
fn a_signed_command_with_an_undefined_code_is_acked_bad_field_and_not_run() {
    // A genuine host's SetConfig whose `has_delay_estimation` byte (body offset 77) is 2:
    // signed and CRC-checked, so the board trusts its cmd_seq and answers it, but the body
    // does not parse: `bad_field`, and the configuration is not taken.
    let mut rig = Rig::<false>::new();
    ready_to_arm(&mut rig);
    let mut other = config();
    other.delay_samples = 7;
    let m = HostMessage::SetConfig {
        cmd_seq: 70,
        config: other,
    };
    let mut payload = [0u8; MAX_PAYLOAD];
    let len = crate::protocol::encode_host_payload(&m, &mut payload).unwrap();
    payload[2 + 77] = 2;
    assert!(rig.host.sign(
        crate::protocol::MessageType::SetConfig.code(),
        &mut payload[..len - 4]
    ));
    let crc = crc::crc32(&payload[..len - 4]).to_le_bytes();
    payload[len - 4..len].copy_from_slice(&crc);
    let mut frame = [0u8; MAX_FRAME];
    let n = crate::protocol::encode_frame(&payload[..len], &mut frame).unwrap();
    let out = rig.send_raw(&frame[..n]);
    assert_eq!(ack_of(&out, 70), AckReason::BadField);
    let st = rig.status_report();
    assert_eq!(st.counters.unauthenticated_frames, 0, "it verified");
    assert_eq!(st.counters.decode_errors, 1);
    assert_eq!(
        rig.sup.settings.map(|s| s.controller.delay_samples),
        Some(usize::from(config().delay_samples)),
        "the earlier configuration stands"
    );
}

#[test]
fn auth_unsigned_forged_replayed_and_wrong_key_frames_are_refused_and_counted() {
    let mut rig = Rig::<false>::new();
    ready_to_arm(&mut rig);
    let arm = HostMessage::Arm { cmd_seq: 50 };
    // Unsigned (counter and tag zero).
    let mut unsigned = [0u8; MAX_FRAME];
    let n = encode_host(&arm, &mut unsigned).unwrap();
    assert_eq!(rig.send_raw(&unsigned[..n]), []);
    // Forged: a signed Disarm turned into an Arm, CRC recomputed.
    let disarm = rig.signed(&HostMessage::Disarm { cmd_seq: 51 });
    let mut payload = [0u8; MAX_PAYLOAD];
    let len = crate::protocol::cobs::decode(&disarm[..disarm.len() - 1], &mut payload).unwrap();
    payload[1] = crate::protocol::MessageType::Arm.code();
    let crc = crc::crc32(&payload[..len - 4]).to_le_bytes();
    payload[len - 4..len].copy_from_slice(&crc);
    let mut forged = [0u8; MAX_FRAME];
    let m = crate::protocol::encode_frame(&payload[..len], &mut forged).unwrap();
    assert_eq!(rig.send_raw(&forged[..m]), []);
    // Signed with another key (another host that never got a session key).
    let mut stranger = HostAuth::new(&[0x33; 32]);
    let mut wrong = [0u8; MAX_FRAME];
    let n = encode_host_signed(&arm, &mut stranger, &mut wrong).unwrap();
    assert_eq!(rig.send_raw(&wrong[..n]), []);
    // Replayed: a genuine SetConfig frame sent again (a changed cmd_seq would need a new tag).
    let setconfig = rig.signed(&HostMessage::SetConfig {
        cmd_seq: 60,
        config: config(),
    });
    assert_eq!(ack_of(&rig.send_raw(&setconfig), 60), AckReason::Ok);
    assert_eq!(rig.send_raw(&setconfig), [], "the replay is not even acked");
    let st = rig.status_report();
    assert_eq!(st.counters.unauthenticated_frames, 4);
    assert_eq!(st.state_flags & ARMED, 0);
    assert!(!rig.board.motors.is_enabled());
    // The genuine host still arms.
    rig.pose(TS_US, true);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::Ok
    );
}

#[test]
fn auth_frames_of_an_old_session_or_boot_are_refused() {
    let mut rig = Rig::<false>::new();
    ready_to_arm(&mut rig);
    let recorded = rig.signed(&HostMessage::Arm { cmd_seq: 70 });
    // A new session (the same host nonce replayed in a Hello): a new key.
    rig.sup.session = None;
    assert_eq!(rig.hello(0xABCD), (true, AckReason::Ok));
    assert_eq!(rig.send_raw(&recorded), []);
    // A reboot: a new supervisor, another boot nonce, the same Hello again.
    let mut rebooted = Rig::<false>::with_key(None);
    rebooted.board.now_us = 1;
    rebooted.sup = Supervisor::new();
    rebooted.sup.start(&mut rebooted.board);
    rebooted.sup.boot_nonce ^= 0xFFFF;
    assert_eq!(
        rebooted
            .send(&HostMessage::Hello {
                host_nonce: 0xABCD,
                virtual_time: false
            })
            .len(),
        1
    );
    assert_eq!(rebooted.send_raw(&recorded), []);
    assert_eq!(rebooted.status_report().counters.unauthenticated_frames, 1);
}

#[test]
fn auth_a_hello_with_the_wrong_key_is_answered_unauthenticated() {
    let mut rig = Rig::<false>::new();
    rig.host = HostAuth::new(&[0x44; 32]);
    let out = rig.send(&HostMessage::Hello {
        host_nonce: 0x7777,
        virtual_time: false,
    });
    match out.as_slice() {
        [BoardMessage::SessionReply {
            accepted: false,
            reason: AckReason::Unauthenticated,
            state_flags,
            tag: 0,
            ..
        }] => assert_ne!(state_flags & state_flags::KEYED, 0),
        other => panic!("one refusal expected, got {other:?}"),
    }
    rig.host = HostAuth::new(&TEST_KEY);
    assert_eq!(
        rig.status_report().session_nonce,
        0xABCD,
        "session unchanged"
    );
}

#[test]
fn auth_a_board_without_key_refuses_to_arm_unless_insecure() {
    let mut rig = Rig::<false>::with_key(Some(LinkKey::Missing));
    rig.host = HostAuth::new(&[0; 32]);
    assert_eq!(rig.hello(0x10), (true, AckReason::Ok));
    ready_to_arm(&mut rig);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::NoKey
    );
    let flags = rig.status_report().state_flags;
    assert_eq!(flags & (state_flags::KEYED | state_flags::INSECURE), 0);

    let mut rig = Rig::<false>::with_key(Some(LinkKey::Insecure));
    rig.host = HostAuth::new(&[0; 32]);
    assert_eq!(rig.hello(0x10), (true, AckReason::Ok));
    ready_to_arm(&mut rig);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::Ok
    );
    let flags = rig.status_report().state_flags;
    assert_eq!(
        flags & (state_flags::KEYED | state_flags::INSECURE),
        state_flags::INSECURE
    );

    let mut rig = Rig::<false>::new();
    let flags = rig.status_report().state_flags;
    assert_eq!(
        flags & (state_flags::KEYED | state_flags::INSECURE),
        state_flags::KEYED
    );
}

#[test]
fn status_counts_the_steps_of_a_run() {
    let mut rig = Rig::<false>::new();
    assert_eq!(rig.sup.status().steps, 0);
    rig.arm_and_run();
    let after = rig.sup.status();
    assert!(after.running && after.armed);
    let steps = after.steps;
    assert!(steps >= 10, "{steps}");
    for _ in 0..5 {
        rig.pose(TS_US, true);
    }
    assert_eq!(rig.sup.status().steps, steps + 5);
}

/// A pose stamped `host_us` arriving at board time `board_us`.
fn pose_at<const H: bool>(rig: &mut Rig<H>, host_us: u64, board_us: u64) -> Vec<BoardMessage> {
    rig.host_us = host_us;
    rig.board.now_us = board_us;
    rig.seq += 1;
    rig.send(&HostMessage::Pose(PoseSample {
        seq: rig.seq,
        host_time_us: host_us,
        x: 0.5,
        y: 0.0,
        psi: 0.0,
        valid: true,
    }))
}

/// Whether the board answered pose `seq` (a telemetry that is not a safety report).
fn answered(out: &[BoardMessage], seq: u32) -> bool {
    telemetry(out)
        .iter()
        .any(|t| t.pose_seq == seq && t.state_flags & state_flags::SAFETY_REPORT == 0)
}

/// A board on the emulator's clock rule in a real-time session (a live host).
fn real_time_host_clock_rig() -> Rig<true> {
    let mut rig = Rig::<true>::new();
    rig.sup.session = None;
    let out = rig.send(&HostMessage::Hello {
        host_nonce: 0xBEEF,
        virtual_time: false,
    });
    assert!(matches!(
        out.as_slice(),
        [BoardMessage::SessionReply { accepted: true, .. }]
    ));
    rig
}

#[test]
fn rule_latency_bound_is_exactly_50ms_over_the_best_latency_plus_200ppm() {
    // Best latency at the last pose; the next arrives 100 ms of board time later, so the
    // allowed growth is 50 ms + 100 ms · 200 ppm = 50.020 ms: at the bound it is used, one
    // microsecond past it it is late (stale, unanswered). The same on the emulator's clock
    // rule in a real-time session.
    for growth_past_bound in [0u64, 1] {
        let mut timer = Rig::<false>::new();
        timer.arm_and_run();
        let mut emulated = real_time_host_clock_rig();
        emulated.arm_and_run();
        for (out, stale_before, stale_after, seq) in [
            {
                let (h, b) = (timer.host_us, timer.board.now_us);
                let before = timer.status_report().counters.stale_poses;
                let out = pose_at(
                    &mut timer,
                    h + 100_000 - 50_020 - growth_past_bound,
                    b + 100_000,
                );
                let seq = timer.seq;
                (out, before, timer.status_report().counters.stale_poses, seq)
            },
            {
                let (h, b) = (emulated.host_us, emulated.board.now_us);
                let before = emulated.status_report().counters.stale_poses;
                let out = pose_at(
                    &mut emulated,
                    h + 100_000 - 50_020 - growth_past_bound,
                    b + 100_000,
                );
                let seq = emulated.seq;
                (
                    out,
                    before,
                    emulated.status_report().counters.stale_poses,
                    seq,
                )
            },
        ] {
            let late = growth_past_bound > 0;
            assert_eq!(
                answered(&out, seq),
                !late,
                "growth past the bound {growth_past_bound}"
            );
            assert_eq!(stale_after - stale_before, u32::from(late));
        }
    }
}

#[test]
fn rule_latency_bound_follows_an_improved_latency() {
    // The latency drops by 30 ms (a queue drained): the bound is 50 ms over the new, lower
    // latency, so a growth of 40 ms over the old one (70 ms over the new) is late.
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let (h, b) = (rig.host_us, rig.board.now_us);
    let out = pose_at(&mut rig, h + 30_000 + 5_000, b + 5_000);
    assert!(answered(&out, rig.seq), "a lower latency is used");
    let (h, b) = (rig.host_us, rig.board.now_us);
    let out = pose_at(&mut rig, h + 5_000 - 70_000 + 60_000, b + 5_000 + 60_000);
    assert!(
        !answered(&out, rig.seq),
        "70 ms over the best latency is late"
    );
}

#[test]
fn rule_in_a_virtual_time_session_the_emulator_never_calls_a_pose_late() {
    // Virtual time: the host's stamps are the clock; the board timer's view of latency means
    // nothing (the host may have stalled for seconds).
    let mut rig = Rig::<true>::new();
    rig.arm_and_run();
    let (h, b) = (rig.host_us, rig.board.now_us);
    let out = pose_at(&mut rig, h + TS_US, b + 3_000_000);
    assert!(answered(&out, rig.seq));
}

/// The step the board ran for pose `seq` (None: not answered, or answered without a step).
fn step_run_for(out: &[BoardMessage], seq: u32) -> Option<u32> {
    telemetry(out)
        .iter()
        .find(|t| t.pose_seq == seq && t.state_flags & state_flags::SAFETY_REPORT == 0)
        .filter(|t| t.state_flags & RUNNING != 0)
        .map(|t| t.step)
}

#[test]
fn rule_the_board_clock_bound_allows_one_step_ahead_and_not_two() {
    // After `arm_and_run` the run's step 0 was at board time B0 and 9 steps have passed on
    // both clocks. At B0 + 12 T_s the controller may run step 13 (12 + 1), not step 15: a
    // pose stamped that far ahead is answered without a step. The same on the emulator's
    // clock rule in a real-time session; in a virtual-time session the host's stamps are the
    // clock and the board timer does not bound them.
    fn check<const H: bool>(mut rig: Rig<H>, bounded: bool) {
        rig.arm_and_run();
        let (start_host, b0) = (rig.host_us - 9 * TS_US, rig.board.now_us - 9 * TS_US);
        let out = pose_at(&mut rig, start_host + 13 * TS_US, b0 + 12 * TS_US);
        assert_eq!(step_run_for(&out, rig.seq), Some(13));
        let out = pose_at(&mut rig, start_host + 15 * TS_US, b0 + 12 * TS_US);
        let ran = step_run_for(&out, rig.seq);
        if bounded {
            assert_ne!(ran, Some(15), "two steps ahead of the board clock");
        } else {
            assert_eq!(ran, Some(15));
        }
    }
    check(Rig::<false>::new(), true);
    check(real_time_host_clock_rig(), true);
    check(Rig::<true>::new(), false);
}

#[test]
fn rule_link_ok_lasts_48ms_after_a_measured_pose() {
    // LINK_OK (and with it `Arm`) holds while the last measured pose is less than
    // 50 ms − 2 ms old.
    let mut rig = Rig::<false>::new();
    rig.pose(TS_US, true);
    rig.wait(47_000);
    assert_ne!(rig.status_report().state_flags & state_flags::LINK_OK, 0);
    rig.wait(1_000);
    assert_eq!(rig.status_report().state_flags & state_flags::LINK_OK, 0);
}

#[test]
fn rule_an_occluded_pose_does_not_start_the_trajectory() {
    let mut rig = Rig::<false>::new();
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::SetConfig {
            cmd_seq,
            config: config()
        }),
        AckReason::Ok
    );
    rig.pose(TS_US, true);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::Ok
    );
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::StartTrajectory {
            cmd_seq,
            start_time_us: 0,
            kind: TrajectoryKind::PaperExperiment,
            initial_estimate: Some([0.5, 0.0, 0.0]),
        }),
        AckReason::Ok
    );
    let out = rig.pose(TS_US, false);
    assert!(telemetry(&out).iter().all(|t| t.state_flags & RUNNING == 0));
    let out = rig.pose(TS_US, true);
    assert_eq!(
        step_run_for(&out, rig.seq),
        Some(0),
        "the measured pose starts it"
    );
}

#[test]
fn rule_the_board_steps_the_controller_at_k_ts_with_its_measurements_and_lost_steps() {
    // An independent replay of what the board must do: the core controller built from the
    // same configuration, stepped at t = k T_s with the pose of step k (None for each step
    // whose frame was lost), gives exactly the commands the board reports, step by step.
    let mut rig = Rig::<false>::new();
    rig.arm_and_run();
    let settings = settings_from_wire(&config()).unwrap();
    let mut oracle =
        BoardController::new(&settings, reference_of(&TrajectoryKind::PaperExperiment)).unwrap();
    oracle.reset(&Pose::new(0.5, 0.0, 0.0));
    let ts = f64::from(settings.controller.sample_time);
    let at = |k: u32| (f64::from(k) * ts) as f32;
    let measured = Pose::new(0.5, 0.0, 0.0);
    for k in 0..10 {
        oracle.step(at(k), Some(&measured));
    }
    // From here the robot is measured off the estimate, so each measurement moves it.
    let measured = Pose::new(0.52, -0.01, 0.02);
    let mut k = 10;
    let mut compared = 0;
    for lost in [false, false, true, true, false, true, false, false] {
        if lost {
            // the frame of step k never arrives; both clocks move on
            rig.host_us += TS_US;
            rig.board.now_us += TS_US;
            rig.seq += 1;
            oracle.step(at(k), None);
            k += 1;
            continue;
        }
        let (h, b) = (rig.host_us + TS_US, rig.board.now_us + TS_US);
        rig.host_us = h;
        rig.board.now_us = b;
        rig.seq += 1;
        let out = rig.send(&HostMessage::Pose(PoseSample {
            seq: rig.seq,
            host_time_us: h,
            x: measured.x,
            y: measured.y,
            psi: measured.z,
            valid: true,
        }));
        let t = telemetry(&out);
        let t = t.iter().find(|t| t.pose_seq == rig.seq).expect("answered");
        assert_eq!(t.step, k);
        let o = oracle.step(at(k), Some(&measured));
        let command = [o.command.x, o.command.y, o.command.z];
        assert_eq!(t.command, command, "step {k}");
        assert_eq!(
            t.estimate,
            [o.pose_estimate.x, o.pose_estimate.y, o.pose_estimate.z]
        );
        compared += 1;
        k += 1;
    }
    assert_eq!(compared, 5);
}

#[test]
fn rule_open_loop_and_saturation_are_flagged() {
    // No speed gains: the wheel loop is open (OPEN_LOOP). A command limit below what the
    // controller asks: SATURATED; a generous one: not.
    for (max_vx, saturated) in [(0.001, true), (10.0, false)] {
        let mut rig = Rig::<false>::new();
        let mut c = config();
        c.max_vx = max_vx;
        c.max_vy = max_vx;
        c.max_w = if saturated { 0.001 } else { 100.0 };
        assert_eq!(
            rig.command(|cmd_seq| HostMessage::SetConfig { cmd_seq, config: c }),
            AckReason::Ok
        );
        rig.pose(TS_US, true);
        assert_eq!(
            rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
            AckReason::Ok
        );
        assert_eq!(
            rig.command(|cmd_seq| HostMessage::StartTrajectory {
                cmd_seq,
                start_time_us: 0,
                kind: TrajectoryKind::PaperExperiment,
                initial_estimate: Some([0.3, -0.2, 0.4]),
            }),
            AckReason::Ok
        );
        let mut flags = 0u16;
        for _ in 0..20 {
            for t in telemetry(&rig.pose(TS_US, true)) {
                assert_ne!(t.state_flags & state_flags::OPEN_LOOP, 0);
                if t.state_flags & RUNNING != 0 {
                    assert_eq!(
                        t.state_flags & state_flags::SATURATED != 0,
                        t.command != t.command_unsaturated,
                        "{t:?}"
                    );
                }
                flags |= t.state_flags;
            }
        }
        if saturated {
            assert_ne!(flags & state_flags::SATURATED, 0, "max_vx {max_vx}");
        }
    }
}

#[test]
fn rule_a_set_config_differing_only_in_its_last_field_is_another_command() {
    // The digest that tells a retry from a reused cmd_seq covers the whole body.
    let mut rig = Rig::<false>::new();
    let seq = 9;
    let c = config();
    let out = rig.send(&HostMessage::SetConfig {
        cmd_seq: seq,
        config: c,
    });
    assert_eq!(ack_of(&out, seq), AckReason::Ok);
    let mut other = c;
    other.telemetry_divider = 2;
    let out = rig.send(&HostMessage::SetConfig {
        cmd_seq: seq,
        config: other,
    });
    assert_eq!(ack_of(&out, seq), AckReason::CmdSeqReused);
}

#[test]
fn rule_a_config_naming_an_undefined_controller_is_refused_and_changes_nothing() {
    // A SetConfig, signed and intact, naming a controller code that does not exist: refused
    // as an invalid configuration, and the board stays unconfigured.
    let mut rig = Rig::<false>::new();
    let mut c = config();
    c.controller = 0xEE;
    let out = rig.send(&HostMessage::SetConfig {
        cmd_seq: 77,
        config: c,
    });
    assert_eq!(ack_of(&out, 77), AckReason::InvalidConfig);
    rig.pose(TS_US, true);
    assert_eq!(
        rig.command(|cmd_seq| HostMessage::Arm { cmd_seq }),
        AckReason::NotConfigured
    );
}
