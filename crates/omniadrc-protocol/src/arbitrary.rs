//! Random protocol messages for tests and fuzzing (cargo feature `arbitrary`; always on in the
//! crate's own tests). Not part of the default API: the firmware and the bindings never see it.
//!
//! [`RandomBits`] turns any source of 64 random bits into random field values and whole
//! messages of either direction ([`RandomBits::host_message`], [`RandomBits::board_message`]),
//! with every field drawn over its whole range: random bit patterns (NaN and infinities
//! included), special values and ordinary magnitudes for `f32`, mostly-valid small codes for
//! enumerations. The protocol fuzz campaign (`crates/omniadrc-fuzz`) drives it with the
//! simulator's generator; the crate's property tests with proptest's.

use super::{
    AckReason, BoardConfig, BoardMessage, BoardStatus, HeadingSpec, HostMessage, LinkCounters,
    LissajousParams, PoseSample, SafetyEvent, SafetyEventKind, Telemetry, TrajectoryKind,
};

/// A source of random bits, and everything derived from it. Implement
/// [`next_u64`](Self::next_u64); the other methods have their meaning fixed here, so the same
/// bits give the same messages whatever the source.
pub trait RandomBits {
    /// Next 64 random bits.
    fn next_u64(&mut self) -> u64;

    /// Next 32 random bits.
    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Uniform in `0..n` (0 if `n == 0`).
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// True with probability 1/n.
    fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }

    /// A random byte.
    fn byte(&mut self) -> u8 {
        self.next_u64() as u8
    }

    /// An `f32` for a message field: random bits (NaN and infinities included), special
    /// values, or ordinary magnitudes.
    fn f32(&mut self) -> f32 {
        match self.below(8) {
            0 | 1 => f32::from_bits(self.next_u32()),
            2 => [
                0.0,
                -0.0,
                f32::NAN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::MIN_POSITIVE,
                1e-45,
            ][self.below(7)],
            _ => (self.next_u32() as f32 / u32::MAX as f32 - 0.5) * 20.0,
        }
    }

    /// Three [`f32`](Self::f32) values.
    fn f32x3(&mut self) -> [f32; 3] {
        [self.f32(), self.f32(), self.f32()]
    }

    /// A small value (`0..8`) three times in four, else a random byte: codes and counts that
    /// are mostly valid.
    fn small_u8(&mut self) -> u8 {
        if self.one_in(4) {
            self.byte()
        } else {
            self.below(8) as u8
        }
    }

    /// Random link counters.
    fn counters(&mut self) -> LinkCounters {
        LinkCounters {
            crc_errors: self.next_u32(),
            decode_errors: self.next_u32(),
            rejected_poses: self.next_u32(),
            stale_poses: self.next_u32(),
            dropped_bytes: self.next_u32(),
            tx_dropped: self.next_u32(),
            unauthenticated_frames: self.next_u32(),
        }
    }

    /// A random host → board message of any kind.
    fn host_message(&mut self) -> HostMessage {
        let cmd_seq = self.next_u32() as u16;
        match self.below(9) {
            7 => HostMessage::Hello {
                host_nonce: self.next_u64(),
                virtual_time: self.one_in(2),
            },
            8 => HostMessage::StatusRequest {
                seq: self.next_u32(),
            },
            0 => HostMessage::Pose(PoseSample {
                seq: self.next_u32(),
                host_time_us: self.next_u64(),
                x: self.f32(),
                y: self.f32(),
                psi: self.f32(),
                valid: self.one_in(2),
            }),
            1 => HostMessage::Heartbeat {
                seq: self.next_u32(),
                host_time_us: self.next_u64(),
            },
            2 => HostMessage::Arm { cmd_seq },
            3 => HostMessage::Disarm { cmd_seq },
            4 => HostMessage::Stop { cmd_seq },
            5 => {
                let kind = match self.below(4) {
                    0 => TrajectoryKind::PaperExperiment,
                    1 => TrajectoryKind::PaperSimulation,
                    2 => TrajectoryKind::Lissajous(LissajousParams {
                        cx: self.f32(),
                        cy: self.f32(),
                        ax: self.f32(),
                        ay: self.f32(),
                        wx: self.f32(),
                        wy: self.f32(),
                        phx: self.f32(),
                        phy: self.f32(),
                        heading: if self.one_in(2) {
                            HeadingSpec::Tangent
                        } else {
                            HeadingSpec::Fixed(self.f32())
                        },
                    }),
                    _ => TrajectoryKind::Constant {
                        x: self.f32(),
                        y: self.f32(),
                        psi: self.f32(),
                    },
                };
                HostMessage::StartTrajectory {
                    cmd_seq,
                    kind,
                    start_time_us: self.next_u64(),
                    initial_estimate: if self.one_in(2) {
                        Some(self.f32x3())
                    } else {
                        None
                    },
                }
            }
            _ => HostMessage::SetConfig {
                cmd_seq,
                config: BoardConfig {
                    delay_samples: self.next_u32() as u16,
                    extended_states: self.small_u8(),
                    discretization: self.small_u8(),
                    controller: self.small_u8(),
                    predictor_stages: self.small_u8(),
                    sample_time: self.f32(),
                    damping: self.f32(),
                    natural_frequency: self.f32(),
                    extra_pole: self.f32(),
                    tracking_gain: self.f32x3(),
                    max_vx: self.f32(),
                    max_vy: self.f32(),
                    max_w: self.f32(),
                    max_wheel_speed: self.f32(),
                    wheel_radius: self.f32(),
                    base_radius: self.f32(),
                    wheel_angle: self.f32(),
                    speed_kp: self.f32(),
                    speed_ki: self.f32(),
                    speed_ff: self.f32(),
                    telemetry_divider: self.small_u8(),
                    delay_estimation: if self.one_in(2) {
                        Some(crate::settings::DelayEstimationSettings {
                            initial: self.f32(),
                            min: self.f32(),
                            max: self.f32(),
                            window: self.f32(),
                            max_rate: self.f32(),
                            min_confidence: self.f32(),
                            probe_amplitude: self.f32(),
                        })
                    } else {
                        None
                    },
                    stage_gain: self.f32x3(),
                    predictor: crate::settings::PredictorSettings {
                        terms: [0; 3].map(|_: u8| usize::from(self.small_u8())),
                        filter_bandwidth: self.f32x3(),
                        outer_bandwidth: self.f32x3(),
                        oscillator: self.f32(),
                    },
                    error_prediction: if self.one_in(2) {
                        crate::settings::ErrorPrediction::InFlight
                    } else {
                        crate::settings::ErrorPrediction::Exponential
                    },
                    blend_start: if self.one_in(2) {
                        Some(crate::settings::BlendLimits {
                            duration: self.f32(),
                            max_speed: self.f32(),
                            max_acceleration: self.f32(),
                            max_turn_rate: self.f32(),
                            max_angular_acceleration: self.f32(),
                        })
                    } else {
                        None
                    },
                    command_filter: self.f32(),
                },
            },
        }
    }

    /// A random board → host message of any kind.
    fn board_message(&mut self) -> BoardMessage {
        match self.below(5) {
            0 => BoardMessage::Telemetry(Telemetry {
                pose_seq: self.next_u32(),
                step: self.next_u32(),
                board_time_us: self.next_u64(),
                estimate: self.f32x3(),
                predicted_disturbance: self.f32x3(),
                command_unsaturated: self.f32x3(),
                command: self.f32x3(),
                applied: self.f32x3(),
                wheel_speeds: self.f32x3(),
                state_flags: self.next_u32() as u16,
                counters: self.counters(),
                step_cost: self.next_u32(),
                delay_estimate: self.f32(),
                delay_confidence: self.f32(),
            }),
            3 => {
                let reason = AckReason::ALL[self.below(AckReason::ALL.len())];
                BoardMessage::SessionReply {
                    host_nonce: self.next_u64(),
                    boot_nonce: self.next_u64(),
                    accepted: reason == AckReason::Ok,
                    reason,
                    state_flags: self.next_u32() as u16,
                    session: self.next_u32(),
                    tag: self.next_u64(),
                }
            }
            4 => BoardMessage::StatusReport(BoardStatus {
                seq: self.next_u32(),
                board_time_us: self.next_u64(),
                state_flags: self.next_u32() as u16,
                session_nonce: self.next_u64(),
                boot_nonce: self.next_u64(),
                sessions: self.next_u32(),
                counters: self.counters(),
                last_safety_event: match self.below(3) {
                    0 => None,
                    k => Some(SafetyEvent {
                        kind: if k == 1 {
                            SafetyEventKind::ZeroCommand
                        } else {
                            SafetyEventKind::Disarm
                        },
                        since_valid_us: self.next_u32(),
                    }),
                },
            }),
            1 => BoardMessage::HeartbeatEcho {
                seq: self.next_u32(),
                board_time_us: self.next_u64(),
                state_flags: self.next_u32() as u16,
            },
            _ => {
                let reason = AckReason::ALL[self.below(AckReason::ALL.len())];
                BoardMessage::Ack {
                    cmd_seq: self.next_u32() as u16,
                    accepted: reason == AckReason::Ok,
                    reason,
                }
            }
        }
    }
}
