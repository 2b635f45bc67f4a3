//! Tests of the protocol as a whole: golden vectors, layout, round trips, corruption,
//! resynchronisation. (The fuzz campaign is `crates/omniadrc-fuzz`.)

use super::arbitrary::RandomBits;
use super::cobs::tests::biased_bytes;
use super::*;
use proptest::prelude::*;

/// proptest's configuration running `cases` cases per property, or the count the
/// `PROPTEST_CASES` environment variable gives when it is set (`make mutants` sets 64: a
/// property only has to fail once under a mutant; `make test` runs the counts written here).
pub(crate) fn cases(cases: u32) -> ProptestConfig {
    let from_env = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok());
    ProptestConfig::with_cases(from_env.unwrap_or(cases))
}

fn host_frame(m: &HostMessage) -> Vec<u8> {
    let mut out = [0u8; MAX_FRAME];
    let n = encode_host(m, &mut out).unwrap();
    out[..n].to_vec()
}

fn board_frame(m: &BoardMessage) -> Vec<u8> {
    let mut out = [0u8; MAX_FRAME];
    let n = encode_board(m, &mut out).unwrap();
    out[..n].to_vec()
}

fn host_payload(m: &HostMessage) -> Vec<u8> {
    let mut out = [0u8; MAX_PAYLOAD];
    let n = encode_host_payload(m, &mut out).unwrap();
    out[..n].to_vec()
}

fn board_payload(m: &BoardMessage) -> Vec<u8> {
    let mut out = [0u8; MAX_PAYLOAD];
    let n = encode_board_payload(m, &mut out).unwrap();
    out[..n].to_vec()
}

/// All accepted host messages in `bytes` (as canonical payloads), and the rejections.
fn stream_host(bytes: &[u8]) -> (Vec<Vec<u8>>, Vec<Rejection>, DecoderCounters) {
    let mut d = PayloadDecoder::new();
    let mut ok = Vec::new();
    let mut bad = Vec::new();
    for r in d.host_messages(bytes) {
        match r {
            Ok(m) => ok.push(host_payload(&m)),
            Err(e) => bad.push(e),
        }
    }
    (ok, bad, *d.counters())
}

fn arm(cmd_seq: u16) -> HostMessage {
    HostMessage::Arm { cmd_seq }
}

fn sample_config() -> BoardConfig {
    BoardConfig {
        delay_samples: 40,
        extended_states: 5,
        discretization: discretization_code::EXACT,
        controller: controller_code::PREDICTIVE_ADRC,
        predictor_stages: 0,
        sample_time: 0.005,
        damping: 1.0,
        natural_frequency: 2.0,
        extra_pole: 20.0,
        tracking_gain: [2.0, 2.0, 3.0],
        max_vx: 0.4,
        max_vy: 0.4,
        max_w: 3.5,
        max_wheel_speed: 0.0,
        wheel_radius: 0.05,
        base_radius: 0.2,
        wheel_angle: core::f32::consts::FRAC_PI_6,
        speed_kp: 0.05,
        speed_ki: 0.5,
        speed_ff: 0.01,
        telemetry_divider: 1,
        delay_estimation: None,
        stage_gain: [3.0, 3.0, 3.0],
        predictor: crate::settings::PredictorSettings::taylor(),
        error_prediction: crate::settings::ErrorPrediction::Exponential,
        blend_start: None,
        command_filter: 0.0,
    }
}

// ---------------------------------------------------------------------------------------------
// Golden vectors, computed independently with Python's zlib.crc32, struct and a textbook COBS.

#[test]
fn golden_vectors() {
    let vectors: [(HostMessage, &str, &str); 3] = [
        (
            arm(0x1234),
            "0710341200000000000000000000000051f40133",
            "050710341201010101010101010101010551f4013300",
        ),
        (
            HostMessage::Pose(PoseSample {
                seq: 1,
                host_time_us: 1000,
                x: 0.5,
                y: -0.25,
                psi: 1.0,
                valid: true,
            }),
            "070101000000e8030000000000000000003f000080be0000803f01000000000000000000000000d1736916",
            "04070101010103e8030101010101010101023f010380be0104803f01010101010101010101010105d173691600",
        ),
        (
            HostMessage::Heartbeat {
                seq: 7,
                host_time_us: 123_456_789,
            },
            "07020700000015cd5b07000000000000000000000000000000001e2844b4",
            "0407020701010515cd5b07010101010101010101010101010101051e2844b400",
        ),
    ];
    let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    for (m, payload, frame) in vectors {
        assert_eq!(hex(&host_payload(&m)), payload);
        assert_eq!(hex(&host_frame(&m)), frame);
        assert_eq!(decode_host_frame(&host_frame(&m)), Ok(m));
    }
    let ack = BoardMessage::Ack {
        cmd_seq: 7,
        accepted: false,
        reason: AckReason::DelayTooLong,
    };
    assert_eq!(hex(&board_payload(&ack)), "07830700000944db8abe");
    assert_eq!(hex(&board_frame(&ack)), "0407830701060944db8abe00");
}

#[test]
fn sizes_match_the_reference_table() {
    let expected = [
        (MessageType::Pose, 25),
        (MessageType::Heartbeat, 12),
        (MessageType::Hello, 9),
        (MessageType::StatusRequest, 4),
        (MessageType::Arm, 2),
        (MessageType::Disarm, 2),
        (MessageType::StartTrajectory, 61),
        (MessageType::Stop, 2),
        (MessageType::SetConfig, 175),
        (MessageType::Telemetry, 130),
        (MessageType::HeartbeatEcho, 14),
        (MessageType::Ack, 4),
        (MessageType::SessionReply, 32),
        (MessageType::StatusReport, 67),
    ];
    assert_eq!(expected.len(), MessageType::ALL.len());
    for (t, len) in expected {
        assert_eq!(t.body_len(), len, "{t:?}");
        assert_eq!(MessageType::from_code(t.code()), Some(t));
        assert!(HEADER_LEN + len + 4 <= MAX_PAYLOAD);
    }
    assert_eq!(MAX_PAYLOAD, 193);
    assert_eq!(MAX_FRAME, 195);
    // The largest payload is a signed SetConfig: 2 header + 175 body + 12 trailer + 4 CRC.
    assert_eq!(HEADER_LEN + 175 + 12 + 4, MAX_PAYLOAD);
    assert_eq!(MIN_PAYLOAD, 6);
    // Random messages of every kind: payload = body + 6 (+ 12 for the authentication trailer
    // of a host frame), frame = payload + 2.
    let mut rng = seeded(3);
    let mut seen = std::collections::HashSet::new();
    for _ in 0..2000 {
        let h = rng.host_message();
        let b = rng.board_message();
        seen.insert(h.message_type());
        seen.insert(b.message_type());
        assert_eq!(host_payload(&h).len(), h.message_type().body_len() + 18);
        assert_eq!(host_frame(&h).len(), h.message_type().body_len() + 20);
        assert_eq!(board_payload(&b).len(), b.message_type().body_len() + 6);
        assert_eq!(board_frame(&b).len(), b.message_type().body_len() + 8);
    }
    assert_eq!(seen.len(), MessageType::ALL.len());
    for code in 0..=255u8 {
        if let Some(t) = MessageType::from_code(code) {
            assert_eq!(t.is_host_to_board(), code < 0x80);
        }
    }
}

#[test]
fn documented_offsets() {
    let t = Telemetry {
        pose_seq: 0x0102_0304,
        step: 5,
        board_time_us: 6,
        estimate: [1.0, 2.0, 3.0],
        predicted_disturbance: [0.0; 3],
        command_unsaturated: [0.0; 3],
        command: [0.0; 3],
        applied: [0.0; 3],
        wheel_speeds: [0.0, 0.0, -1.5],
        state_flags: state_flags::ARMED | state_flags::LINK_OK,
        counters: LinkCounters {
            crc_errors: 11,
            decode_errors: 12,
            rejected_poses: 13,
            stale_poses: 14,
            dropped_bytes: 15,
            tx_dropped: 16,
            unauthenticated_frames: 17,
        },
        step_cost: 0xAABB_CCDD,
        delay_estimate: 0.25,
        delay_confidence: 0.75,
    };
    let p = board_payload(&BoardMessage::Telemetry(t));
    let body = &p[2..p.len() - 4];
    assert_eq!(&body[0..4], &0x0102_0304u32.to_le_bytes());
    assert_eq!(&body[16..20], &1.0f32.to_le_bytes());
    assert_eq!(&body[84..88], &(-1.5f32).to_le_bytes());
    assert_eq!(&body[88..90], &(0b101u16).to_le_bytes());
    for (i, v) in [11u32, 12, 13, 14, 15, 16, 17].iter().enumerate() {
        assert_eq!(&body[90 + 4 * i..94 + 4 * i], &v.to_le_bytes());
    }
    assert_eq!(&body[118..122], &0xAABB_CCDDu32.to_le_bytes());
    assert_eq!(&body[122..126], &0.25f32.to_le_bytes());
    assert_eq!(&body[126..130], &0.75f32.to_le_bytes());

    let c = sample_config();
    let p = host_payload(&HostMessage::SetConfig {
        cmd_seq: 9,
        config: c,
    });
    let body = &p[2..p.len() - 16];
    assert_eq!(&body[2..4], &40u16.to_le_bytes());
    assert_eq!(body[4], 5);
    assert_eq!(&body[8..12], &0.005f32.to_le_bytes());
    assert_eq!(&body[32..36], &3.0f32.to_le_bytes());
    assert_eq!(&body[44..48], &3.5f32.to_le_bytes());
    assert_eq!(&body[60..64], &core::f32::consts::FRAC_PI_6.to_le_bytes());
    assert_eq!(&body[72..76], &0.01f32.to_le_bytes());
    assert_eq!(body[76], 1);
    assert!(
        body[77..106].iter().all(|&b| b == 0),
        "no estimation: zero bits"
    );
    // The stage gain (default 3 1/s per axis), the paper's predictor (every term, no
    // filters), the exponential error prediction, the curve start, no command filter: zero
    // bits from 121 on.
    for i in 0..3 {
        assert_eq!(&body[106 + 4 * i..110 + 4 * i], &3.0f32.to_le_bytes());
    }
    assert_eq!(
        &body[118..121],
        &[crate::settings::MAX_EXTENDED_STATES as u8; 3]
    );
    assert!(
        body[121..].iter().all(|&b| b == 0),
        "no filter, curve start, no command filter"
    );
    assert_eq!(body.len(), 175);
    let blended = BoardConfig {
        stage_gain: [1.0, 2.0, 4.0],
        predictor: crate::settings::PredictorSettings {
            terms: [2, 3, 1],
            filter_bandwidth: [5.0, 6.0, 7.0],
            outer_bandwidth: [0.5, 0.0, 0.25],
            oscillator: 0.75,
        },
        error_prediction: crate::settings::ErrorPrediction::InFlight,
        blend_start: Some(crate::settings::BlendLimits {
            duration: 4.0,
            max_speed: 0.3,
            max_acceleration: 0.2,
            max_turn_rate: 1.25,
            max_angular_acceleration: 2.5,
        }),
        command_filter: 40.0,
        ..c
    };
    let m = HostMessage::SetConfig {
        cmd_seq: 9,
        config: blended,
    };
    let p = host_payload(&m);
    let body = &p[2..p.len() - 16];
    for (at, v) in [
        (106, 1.0f32),
        (110, 2.0),
        (114, 4.0),
        (121, 5.0),
        (125, 6.0),
        (129, 7.0),
        (133, 0.5),
        (137, 0.0),
        (141, 0.25),
        (145, 0.75),
        (151, 4.0),
        (155, 0.3),
        (159, 0.2),
        (163, 1.25),
        (167, 2.5),
        (171, 40.0),
    ] {
        assert_eq!(&body[at..at + 4], &v.to_le_bytes(), "offset {at}");
    }
    assert_eq!(&body[118..121], &[2, 3, 1]);
    assert_eq!((body[149], body[150]), (1, 1));
    assert_eq!(decode_host(&p), Ok(m));
    // Refused by offset: an error-prediction code other than 0/1; a blend flag or an
    // estimation flag other than 0/1; a blend slot, or an estimation slot (in its first field
    // or its last, 102..106), that is not zero bits without its flag.
    for (at, byte, offset) in [
        (149usize, 2u8, 149usize),
        (150, 2, 150),
        (154, 0x3f, 151),
        (77, 2, 77),
        (80, 0x3f, 78),
        (105, 0x3f, 102),
    ] {
        let mut bad = host_payload(&HostMessage::SetConfig {
            cmd_seq: 9,
            config: c,
        });
        bad[2 + at] = byte;
        let bad = with_crc(bad);
        assert_eq!(
            decode_host(&bad),
            Err(ProtocolError::BadField {
                message_type: 0x14,
                offset
            }),
            "offset {at}"
        );
    }
    let mut e = crate::settings::DelayEstimationSettings::new(0.25, 0.05, 1.2);
    e.probe_amplitude = 0.03;
    let with = BoardConfig {
        delay_estimation: Some(e),
        ..c
    };
    let m = HostMessage::SetConfig {
        cmd_seq: 9,
        config: with,
    };
    let p = host_payload(&m);
    let body = &p[2..p.len() - 16];
    assert_eq!(body[77], 1);
    for (at, v) in [
        (78, 0.25f32),
        (82, 0.05),
        (86, 1.2),
        (90, 1.0),
        (94, 0.5),
        (98, 0.7),
        (102, 0.03),
    ] {
        assert_eq!(&body[at..at + 4], &v.to_le_bytes(), "offset {at}");
    }
    assert_eq!(decode_host(&p), Ok(m));

    let s = HostMessage::StartTrajectory {
        cmd_seq: 3,
        kind: TrajectoryKind::Lissajous(LissajousParams {
            cx: 1.0,
            cy: 2.0,
            ax: 3.0,
            ay: 4.0,
            wx: 5.0,
            wy: 6.0,
            phx: 7.0,
            phy: 8.0,
            heading: HeadingSpec::Fixed(9.0),
        }),
        start_time_us: 0x1122_3344_5566_7788,
        initial_estimate: Some([0.5, 0.0, 0.0]),
    };
    let p = host_payload(&s);
    let body = &p[2..p.len() - 4];
    assert_eq!(&body[2..10], &0x1122_3344_5566_7788u64.to_le_bytes());
    assert_eq!((body[10], body[11]), (2, 0));
    for i in 0..9 {
        assert_eq!(
            &body[12 + 4 * i..16 + 4 * i],
            &((i + 1) as f32).to_le_bytes()
        );
    }
    assert_eq!(body[48], 1);
    assert_eq!(&body[49..53], &0.5f32.to_le_bytes());
}

// ---------------------------------------------------------------------------------------------
// Errors of each kind, and what they are counted as.

fn with_crc(mut p: Vec<u8>) -> Vec<u8> {
    let n = p.len() - 4;
    let c = crc::crc32(&p[..n]).to_le_bytes();
    p[n..].copy_from_slice(&c);
    p
}

#[test]
fn each_error_kind_is_reported_and_counted() {
    let good = host_payload(&arm(5));
    // Version 1 (the previous one) with a valid CRC.
    let mut v2 = good.clone();
    v2[0] = 1;
    let v2 = with_crc(v2);
    assert_eq!(
        decode_host(&v2),
        Err(ProtocolError::BadVersion { version: 1 })
    );
    // Same change without fixing the CRC: a CRC error, not a version error.
    let mut v2bad = good.clone();
    v2bad[0] = 1;
    assert!(matches!(
        decode_host(&v2bad),
        Err(ProtocolError::Crc { .. })
    ));
    // Board type sent to the board.
    let mut wrong = good.clone();
    wrong[1] = MessageType::Ack.code();
    let wrong = with_crc(wrong);
    assert_eq!(
        decode_host(&wrong),
        Err(ProtocolError::UnknownType { message_type: 0x83 })
    );
    assert!(matches!(
        decode_board(&good),
        Err(ProtocolError::UnknownType { message_type: 0x10 })
    ));
    // Too short and bad length.
    assert_eq!(
        decode_host(&good[..5]),
        Err(ProtocolError::TooShort { len: 5 })
    );
    let mut long = good.clone();
    long.insert(4, 0xAA);
    let long = with_crc(long);
    assert_eq!(
        decode_host(&long),
        Err(ProtocolError::BadLength {
            message_type: 0x10,
            expected: 2,
            actual: 3
        })
    );
    // Bad fields: bool = 2, unknown kind, heading tangent on a constant, non-zero unused slot,
    // unknown ack reason.
    let pose = host_payload(&HostMessage::Pose(PoseSample {
        seq: 1,
        host_time_us: 2,
        x: 0.0,
        y: 0.0,
        psi: 0.0,
        valid: false,
    }));
    let mut p = pose.clone();
    p[2 + 24] = 2;
    assert_eq!(
        decode_host(&with_crc(p)),
        Err(ProtocolError::BadField {
            message_type: 0x01,
            offset: 24
        })
    );
    let start = host_payload(&HostMessage::StartTrajectory {
        cmd_seq: 1,
        kind: TrajectoryKind::Constant {
            x: 1.0,
            y: 2.0,
            psi: 3.0,
        },
        start_time_us: 0,
        initial_estimate: None,
    });
    for (offset, value) in [(10usize, 4u8), (11, 1), (12 + 4 * 3, 1), (49, 1), (48, 2)] {
        let mut p = start.clone();
        p[2 + offset] = value;
        assert_eq!(
            decode_host(&with_crc(p)),
            Err(ProtocolError::BadField {
                message_type: 0x12,
                offset
            }),
            "offset {offset}"
        );
    }
    let ack = board_payload(&BoardMessage::Ack {
        cmd_seq: 1,
        accepted: true,
        reason: AckReason::Ok,
    });
    let mut p = ack.clone();
    p[2 + 3] = AckReason::ALL.len() as u8;
    assert_eq!(
        decode_board(&with_crc(p)),
        Err(ProtocolError::BadField {
            message_type: 0x83,
            offset: 3
        })
    );

    // Through the stream decoder: each lands in its counter, a command keeps its cmd_seq.
    let mut stream = Vec::new();
    let frame = |p: &[u8]| {
        let mut out = [0u8; MAX_FRAME];
        let n = encode_frame(p, &mut out).unwrap();
        out[..n].to_vec()
    };
    stream.extend(frame(&v2));
    stream.extend(frame(&v2bad));
    stream.extend(frame(&wrong));
    stream.extend(frame(&good[..5]));
    stream.extend(frame(&long));
    let mut bad_start = start.clone();
    bad_start[2 + 10] = 9;
    stream.extend(frame(&with_crc(bad_start)));
    stream.extend([0x03, 0x11, 0x00]); // truncated COBS block
    stream.extend(host_frame(&arm(77)));
    let (ok, bad, c) = stream_host(&stream);
    assert_eq!(ok, vec![host_payload(&arm(77))]);
    assert_eq!(bad.len(), 7);
    assert_eq!(c.version_errors, 1);
    assert_eq!(c.crc_errors, 1);
    assert_eq!(c.type_errors, 1);
    assert_eq!(c.too_short_errors, 1);
    assert_eq!(c.length_errors, 1);
    assert_eq!(c.field_errors, 1);
    assert_eq!(c.cobs_errors, 1);
    assert_eq!(c.decode_errors(), 6);
    // Verified frames: wrong, long, bad_start (rejected later, by type/length/field) and arm77.
    assert_eq!(c.frames, 4);
    // cmd_seq is known exactly for CRC-valid command frames.
    let seqs: Vec<_> = bad.iter().map(|r| r.cmd_seq).collect();
    assert_eq!(seqs, vec![None, None, None, None, Some(5), Some(1), None]);
    assert_eq!(AckReason::for_error(&bad[4].error), AckReason::BadLength);
    assert_eq!(AckReason::for_error(&bad[5].error), AckReason::BadField);
    assert_eq!(AckReason::for_error(&bad[0].error), AckReason::BadVersion);
    assert_eq!(AckReason::for_error(&bad[2].error), AckReason::UnknownType);
}

#[test]
fn frames_counter_counts_verified_frames() {
    // Verified frames = passed COBS, length, CRC, version (type/length/field come later).
    let mut stream = host_frame(&arm(1));
    stream.extend(board_frame(&BoardMessage::HeartbeatEcho {
        seq: 1,
        board_time_us: 2,
        state_flags: 0,
    }));
    let (ok, bad, c) = stream_host(&stream);
    assert_eq!((ok.len(), bad.len(), c.frames, c.type_errors), (1, 1, 2, 1));
}

#[test]
fn idle_zeros_and_crc_errors_count_dropped_bytes() {
    let mut f = host_frame(&arm(1));
    let mut s = vec![0u8; 5];
    s.extend(&f);
    s.extend([0, 0]);
    let (ok, bad, c) = stream_host(&s);
    assert_eq!((ok.len(), bad.len(), c.dropped_bytes), (1, 0, 0));
    let n = f.len();
    f[3] ^= 0x40;
    let (ok, bad, c) = stream_host(&f);
    assert_eq!((ok.len(), bad.len(), c.crc_errors), (0, 1, 1));
    assert_eq!(c.dropped_bytes as usize, n - 1);
}

#[test]
fn small_decoder_overflows_and_recovers() {
    let telemetry = BoardMessage::Telemetry(Telemetry {
        pose_seq: 1,
        step: 2,
        board_time_us: 3,
        estimate: [1.0; 3],
        predicted_disturbance: [1.0; 3],
        command_unsaturated: [1.0; 3],
        command: [1.0; 3],
        applied: [1.0; 3],
        wheel_speeds: [1.0; 3],
        state_flags: 0,
        counters: LinkCounters::default(),
        step_cost: 0,
        delay_estimate: 0.0,
        delay_confidence: 0.0,
    });
    let ack = BoardMessage::Ack {
        cmd_seq: 4,
        accepted: true,
        reason: AckReason::Ok,
    };
    let mut s = board_frame(&telemetry);
    let tl = s.len();
    s.extend(board_frame(&ack));
    let mut d = FrameDecoder::<16>::new();
    let events: Vec<_> = d.board_messages(&s).collect();
    assert_eq!(events.len(), 2);
    assert!(matches!(
        events[0],
        Err(Rejection {
            error: ProtocolError::Overflow { capacity: 16 },
            ..
        })
    ));
    assert_eq!(events[1], Ok(ack));
    assert_eq!(d.counters().overflow_errors, 1);
    assert_eq!(d.counters().dropped_bytes as usize, tl - 1);
    assert!(!d.in_frame());
}

#[test]
fn reset_drops_a_partial_frame() {
    let f = host_frame(&arm(9));
    let mut d = PayloadDecoder::new();
    for &b in &f[..4] {
        assert!(d.push_host(b).is_none());
    }
    assert!(d.in_frame());
    d.reset();
    assert_eq!(d.counters().dropped_bytes, 4);
    let got: Vec<_> = d.host_messages(&f).collect();
    assert_eq!(got, vec![Ok(arm(9))]);
    d.reset_counters();
    assert_eq!(*d.counters(), DecoderCounters::default());
}

#[test]
fn buffers_too_small_are_errors() {
    let m = HostMessage::SetConfig {
        cmd_seq: 1,
        config: sample_config(),
    };
    let mut small = [0u8; 20];
    assert!(matches!(
        encode_host(&m, &mut small),
        Err(ProtocolError::BufferTooSmall { .. })
    ));
    assert!(matches!(
        encode_host_payload(&m, &mut small),
        Err(ProtocolError::BufferTooSmall { .. })
    ));
    let mut exact = [0u8; SET_CONFIG_BODY_LEN + 20];
    assert_eq!(encode_host(&m, &mut exact), Ok(SET_CONFIG_BODY_LEN + 20));
}

#[test]
fn config_check() {
    let c = sample_config();
    assert_eq!(c.check(256, 6), Ok(()));
    // 40 samples: a delay line of exactly 40 holds it, one of 39 does not.
    assert_eq!(c.check(40, 6), Ok(()));
    assert_eq!(c.check(39, 6), Err(AckReason::DelayTooLong));
    let bad: [fn(&mut BoardConfig); 9] = [
        |c| c.sample_time = 0.0,
        |c| c.damping = f32::NAN,
        |c| c.tracking_gain[2] = -1.0,
        |c| c.max_wheel_speed = -1.0,
        |c| c.extended_states = 7,
        |c| c.extended_states = 0,
        |c| c.discretization = 2,
        |c| c.controller = controller_code::SUB_PREDICTOR, // needs stages ≥ 1
        |c| c.telemetry_divider = 0,
    ];
    for (i, f) in bad.iter().enumerate() {
        let mut b = c;
        f(&mut b);
        assert_eq!(b.check(256, 6), Err(AckReason::InvalidConfig), "case {i}");
    }
    let mut b2 = c;
    b2.controller = controller_code::SUB_PREDICTOR;
    b2.predictor_stages = 4;
    assert_eq!(b2.check(256, 6), Ok(()));
}

#[test]
fn ack_reason_codes_are_dense_and_round_trip() {
    for (i, r) in AckReason::ALL.iter().enumerate() {
        assert_eq!(usize::from(r.code()), i);
        assert_eq!(AckReason::from_code(r.code()), Some(*r));
    }
    assert_eq!(AckReason::from_code(AckReason::ALL.len() as u8), None);
}

#[test]
fn errors_display() {
    let e = ProtocolError::BadLength {
        message_type: 0x10,
        expected: 2,
        actual: 3,
    };
    assert_eq!(
        e.to_string(),
        "message type 0x10: body of 3 bytes, expected 2"
    );
    assert!(ProtocolError::Cobs(cobs::CobsError::Truncated)
        .to_string()
        .contains("COBS"));
}

// ---------------------------------------------------------------------------------------------
// Properties.

/// proptest's own generator, seeded, as a source of random messages.
struct Seeded(proptest::test_runner::TestRng);

impl RandomBits for Seeded {
    fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

fn seeded(seed: u64) -> Seeded {
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    Seeded(proptest::test_runner::TestRng::from_seed(
        proptest::test_runner::RngAlgorithm::ChaCha,
        &bytes,
    ))
}

fn host_msg() -> impl Strategy<Value = HostMessage> {
    any::<u64>().prop_map(|s| seeded(s).host_message())
}

fn board_msg() -> impl Strategy<Value = BoardMessage> {
    any::<u64>().prop_map(|s| seeded(s).board_message())
}

fn has_nan<T: core::fmt::Debug>(m: &T) -> bool {
    format!("{m:?}").contains("NaN")
}

proptest! {
    #![proptest_config(cases(3000))]

    #[test]
    fn host_round_trip(m in host_msg(), lead in 0usize..3) {
        let f = host_frame(&m);
        prop_assert!(f.len() <= MAX_FRAME);
        prop_assert_eq!(f.iter().filter(|&&b| b == 0).count(), 1);
        let mut s = vec![0u8; lead];
        s.extend(&f);
        let mut d = PayloadDecoder::new();
        let got: Vec<_> = d.host_messages(&s).collect();
        prop_assert_eq!(got.len(), 1);
        let back = got[0].unwrap();
        prop_assert_eq!(host_payload(&back), host_payload(&m));
        prop_assert!(back == m || has_nan(&m));
        let direct = decode_host(&host_payload(&m)).unwrap();
        prop_assert_eq!(host_payload(&direct), host_payload(&m));
        prop_assert_eq!(d.counters().frames, 1);
        prop_assert_eq!(d.counters().dropped_bytes, 0);
    }

    #[test]
    fn a_signed_frame_is_one_frame_the_board_verifies(m in host_msg()) {
        // A host and a board with a session between them (as after Hello / SessionReply).
        let (mut board, mut host) = super::auth::tests::pair(&[0x5A; 32], &[0x5A; 32], 0x5678);
        let mut out = [0u8; MAX_FRAME];
        let n = encode_host_signed(&m, &mut host, &mut out).unwrap();
        // The length returned is the frame's: COBS bytes (never 0) and the delimiter last.
        prop_assert!((MIN_PAYLOAD + 2..=MAX_FRAME).contains(&n));
        prop_assert_eq!(out[n - 1], 0);
        prop_assert!(out[..n - 1].iter().all(|&b| b != 0));
        let mut d = PayloadDecoder::new();
        let mut frames = 0;
        for (i, &b) in out[..n].iter().enumerate() {
            if let Some(r) = d.push(b) {
                prop_assert_eq!(i, n - 1, "the frame ends at its delimiter");
                let frame = r.unwrap();
                prop_assert_eq!(board.verify(&frame), Ok(()));
                let back = frame.decode_host().unwrap();
                prop_assert_eq!(host_payload(&back), host_payload(&m));
                frames += 1;
            }
        }
        prop_assert_eq!(frames, 1);
    }

    #[test]
    fn a_commands_cmd_seq_is_the_first_field_of_its_body(m in host_msg()) {
        // Arm, Disarm, Stop, StartTrajectory and SetConfig carry a cmd_seq, the u16 at body
        // offset 0 (the reference in the crate header); the other host messages none.
        let p = host_payload(&m);
        let command = matches!(
            m.message_type(),
            MessageType::Arm
                | MessageType::Disarm
                | MessageType::Stop
                | MessageType::StartTrajectory
                | MessageType::SetConfig
        );
        let on_wire = u16::from_le_bytes([p[HEADER_LEN], p[HEADER_LEN + 1]]);
        prop_assert_eq!(m.cmd_seq(), command.then_some(on_wire));
    }

    #[test]
    fn board_round_trip(m in board_msg()) {
        let f = board_frame(&m);
        prop_assert!(f.len() <= MAX_FRAME);
        let back = decode_board_frame(&f).unwrap();
        prop_assert_eq!(board_payload(&back), board_payload(&m));
        prop_assert!(back == m || has_nan(&m));
        let mut d = PayloadDecoder::new();
        let got: Vec<_> = d.board_messages(&f).collect();
        prop_assert_eq!(got.len(), 1);
        prop_assert_eq!(board_payload(&got[0].unwrap()), board_payload(&m));
    }

    /// Any byte stream, through decoders of three capacities: no panic, every event counted.
    #[test]
    fn arbitrary_streams_never_panic(
        bytes in biased_bytes(&[0, 0, 1, 2, 3], 2000)
    ) {
        let mut a = PayloadDecoder::new();
        let mut b = FrameDecoder::<8>::new();
        let mut c = FrameDecoder::<0>::new();
        let (mut ea, mut eb, mut ec) = (0u32, 0u32, 0u32);
        for &x in &bytes {
            if let Some(r) = a.push_host(x) { ea += 1; let _ = r; }
            if let Some(r) = b.push_board(x) { eb += 1; let _ = r; }
            if let Some(r) = c.push(x) { ec += 1; prop_assert!(r.is_err()); }
        }
        for (d, e) in [(a.counters(), ea), (b.counters(), eb), (c.counters(), ec)] {
            let messages_ok = e - d.crc_errors - d.decode_errors();
            prop_assert!(messages_ok <= d.frames);
            prop_assert!(d.dropped_bytes as usize <= bytes.len());
        }
    }

    #[test]
    fn stream_and_one_shot_cobs_agree(
        data in biased_bytes(&[1, 0xFF, 2, 3, 4, 5, 6, 7, 8], 700)
    ) {
        prop_assert!(cobs_agree(&data));
    }
}

proptest! {
    #![proptest_config(cases(48))]

    /// Every single-bit flip anywhere in a frame (delimiter included): the corrupted frame is
    /// never accepted, and the next frame is recovered (also the one after it when the
    /// corruption destroyed the delimiter).
    #[test]
    fn every_single_bit_flip_is_rejected(a in host_msg(), b in host_msg(), c in host_msg()) {
        let fa = host_frame(&a);
        let fb = host_frame(&b);
        let fc = host_frame(&c);
        for bit in 0..fa.len() * 8 {
            let mut bad = fa.clone();
            bad[bit / 8] ^= 1 << (bit % 8);
            let mut s = vec![0u8];
            s.extend(&bad);
            s.extend(&fb);
            s.extend(&fc);
            let (ok, rejected, _) = stream_host(&s);
            let expected = if *bad.last().unwrap() == 0 {
                vec![host_payload(&b), host_payload(&c)]
            } else {
                vec![host_payload(&c)]
            };
            prop_assert_eq!(ok, expected, "bit {}", bit);
            prop_assert!(!rejected.is_empty());
        }
    }

    /// Every truncation of a frame is rejected and the next frame is recovered.
    #[test]
    fn every_truncation_is_rejected(a in board_msg(), b in board_msg()) {
        let fa = board_frame(&a);
        let fb = board_frame(&b);
        for keep in 1..fa.len() - 1 {
            let mut s = fa[..keep].to_vec();
            s.push(0);
            s.extend(&fb);
            let mut d = PayloadDecoder::new();
            let got: Vec<_> = d.board_messages(&s).collect();
            prop_assert_eq!(got.len(), 2, "keep {}", keep);
            prop_assert!(got[0].is_err());
            prop_assert_eq!(board_payload(&got[1].unwrap()), board_payload(&b));
        }
    }
}

proptest! {
    #![proptest_config(cases(2000))]

    /// Bursts of 2–32 bits anywhere in the frame.
    #[test]
    fn bursts_are_rejected(a in host_msg(), b in host_msg(), start in any::<prop::sample::Index>(),
                           len in 2usize..=32, inner in any::<u32>()) {
        let mut fa = host_frame(&a);
        let bits = fa.len() * 8;
        let start = start.index(bits - len + 1);
        for i in 0..len {
            if i == 0 || i == len - 1 || (inner >> (i % 32)) & 1 == 1 {
                let bit = start + i;
                fa[bit / 8] ^= 1 << (bit % 8);
            }
        }
        let mut s = vec![0u8];
        s.extend(&fa);
        s.extend(host_frame(&b));
        s.extend(host_frame(&arm(1)));
        let (ok, _, _) = stream_host(&s);
        let mut expected = Vec::new();
        if *fa.last().unwrap() == 0 {
            expected.push(host_payload(&b));
        }
        expected.push(host_payload(&arm(1)));
        prop_assert_eq!(ok, expected);
    }

    /// Garbage, then frames: every frame that starts after a delimiter is recovered.
    #[test]
    fn frames_after_garbage_are_recovered(
        garbage in biased_bytes(&[0, 1, 2, 0xFF], 400),
        msgs in proptest::collection::vec(host_msg(), 1..5),
    ) {
        let mut s = garbage.clone();
        for m in &msgs {
            s.extend(host_frame(m));
        }
        let (ok, _, _) = stream_host(&s);
        let skip = usize::from(!(garbage.is_empty() || *garbage.last().unwrap() == 0));
        let expected: Vec<_> = msgs.iter().skip(skip).map(host_payload).collect();
        prop_assert_eq!(ok, expected);
    }

}

/// Checks one COBS property on random data (used by the campaign's tests): the stream
/// decoder and the one-shot decoder agree.
fn cobs_agree(data: &[u8]) -> bool {
    let mut one = [0u8; 1024];
    let a = cobs::decode(data, &mut one);
    let mut d = cobs::CobsDecoder::new();
    let mut n = 0usize;
    let mut two = [0u8; 1024];
    for &b in data {
        if b == 0 {
            return a == Err(cobs::CobsError::ZeroByte);
        }
        if let Some(v) = d.feed(b) {
            two[n] = v;
            n += 1;
        }
    }
    match (a, d.finish()) {
        (Ok(len), Ok(())) => len == n && one[..len] == two[..n],
        (Err(e), Err(f)) => e == f,
        _ => false,
    }
}

#[test]
fn the_shortest_payload_is_header_and_crc_and_one_byte_less_is_too_short() {
    // version, a board type, no body, CRC: exactly MIN_PAYLOAD bytes verify (the body's
    // length is the decoder's business); one byte less is TooShort.
    let mut p = [0u8; MIN_PAYLOAD];
    p[0] = PROTOCOL_VERSION;
    p[1] = MessageType::Ack.code();
    let crc = crc::crc32(&p[..HEADER_LEN]).to_le_bytes();
    p[HEADER_LEN..].copy_from_slice(&crc);
    assert!(Frame::verify(&p).is_ok());
    assert!(matches!(
        Frame::verify(&p[..MIN_PAYLOAD - 1]),
        Err(ProtocolError::TooShort { len }) if len == MIN_PAYLOAD - 1
    ));
}

#[test]
fn encode_frame_needs_room_for_cobs_and_the_delimiter_exactly() {
    let payload = [0x11u8; 40];
    let needed = cobs::max_encoded_len(payload.len()) + 1;
    let mut out = [0u8; MAX_FRAME];
    let n = encode_frame(&payload, &mut out[..needed]).unwrap();
    assert_eq!(
        n, needed,
        "no zero byte in the payload: the worst case is met exactly"
    );
    assert_eq!(out[n - 1], 0);
    assert_eq!(
        encode_frame(&payload, &mut out[..needed - 1]),
        Err(ProtocolError::BufferTooSmall {
            needed,
            available: needed - 1
        })
    );
}

#[test]
fn state_flags_are_the_documented_bits() {
    use state_flags::*;
    let table = [
        (ARMED, 0),
        (RUNNING, 1),
        (LINK_OK, 2),
        (ZERO_COMMAND, 3),
        (FAULT, 4),
        (CONFIGURED, 5),
        (OCCLUDED, 6),
        (SATURATED, 7),
        (LINK_LOST_DISARMED, 8),
        (OPEN_LOOP, 9),
        (EMULATOR, 10),
        (WATCHDOG_RESET, 11),
        (STEP_COST_INSTRUCTIONS, 12),
        (SAFETY_REPORT, 13),
        (KEYED, 14),
        (INSECURE, 15),
    ];
    for (flag, bit) in table {
        assert_eq!(flag, 1u16 << bit, "bit {bit}");
    }
}

#[test]
fn message_direction_is_the_high_bit_of_the_type_code() {
    for t in MessageType::ALL {
        assert_eq!(t.is_host_to_board(), t.code() < 0x80, "{t:?}");
    }
    assert!(MessageType::Telemetry.code() == 0x81 && !MessageType::Telemetry.is_host_to_board());
}

#[test]
fn a_verified_frame_reports_its_counter_and_its_boundaries() {
    // Host frames: the counter of the trailer, 1, 2, 3 … per signed frame; board frames: 0.
    let mut host = HostAuth::new(&[0x42; 32]);
    for expected in 1..=3u32 {
        let mut p = [0u8; MAX_PAYLOAD];
        let n = encode_host_payload_signed(&HostMessage::Arm { cmd_seq: 9 }, &mut host, &mut p)
            .unwrap();
        let frame = Frame::verify(&p[..n]).unwrap();
        assert_eq!(frame.counter(), expected);
        assert_eq!(frame.decode_host(), Ok(HostMessage::Arm { cmd_seq: 9 }));
    }
    let ack = board_payload(&BoardMessage::Ack {
        cmd_seq: 1,
        accepted: true,
        reason: AckReason::Ok,
    });
    assert_eq!(Frame::verify(&ack).unwrap().counter(), 0);
    // A host payload just long enough for header, trailer and CRC (an empty body) verifies;
    // its body is then too short for the type (BadLength), not the frame (TooShort).
    let mut empty = vec![PROTOCOL_VERSION, MessageType::Arm.code()];
    empty.extend_from_slice(&[0u8; 12]);
    let crc = crc::crc32(&empty).to_le_bytes();
    empty.extend_from_slice(&crc);
    assert_eq!(empty.len(), MIN_PAYLOAD + 12);
    let frame = Frame::verify(&empty).unwrap();
    assert_eq!(frame.body(), &[] as &[u8]);
    assert!(matches!(
        frame.decode_host(),
        Err(ProtocolError::BadLength { actual: 0, .. })
    ));
    // 0x80 is the first board → host code: a six-byte payload of that type is a frame (no
    // trailer to make room for), of an unknown type.
    let mut board = vec![PROTOCOL_VERSION, 0x80];
    let crc = crc::crc32(&board).to_le_bytes();
    board.extend_from_slice(&crc);
    let frame = Frame::verify(&board).unwrap();
    assert_eq!(frame.counter(), 0);
    assert_eq!(
        frame.decode_board(),
        Err(ProtocolError::UnknownType { message_type: 0x80 })
    );
}

/// The names are the protocol's documented spellings (a message dict's `"type"`, an ack's
/// `"reason"`, a safety event's kind, the scenario's `error_prediction`), written out here by
/// hand; each type's inherent `name` and its [`Code`] name agree, and every ack reason reads
/// as a sentence of its own.
#[test]
fn code_names_are_the_documented_spellings() {
    use super::schema::Code;
    fn names<C: Code>() -> Vec<&'static str> {
        C::ALL.iter().map(|c| c.name()).collect()
    }
    let types: Vec<_> = MessageType::ALL.iter().map(|t| t.name()).collect();
    assert_eq!(
        types,
        [
            "pose",
            "heartbeat",
            "hello",
            "status_request",
            "arm",
            "disarm",
            "start_trajectory",
            "stop",
            "set_config",
            "telemetry",
            "heartbeat_echo",
            "ack",
            "session",
            "status",
        ]
    );
    let reasons = [
        "ok",
        "bad_version",
        "unknown_type",
        "bad_length",
        "bad_field",
        "not_armed",
        "already_armed",
        "not_configured",
        "invalid_config",
        "delay_too_long",
        "busy",
        "not_running",
        "fault",
        "link_down",
        "no_session",
        "session_busy",
        "cmd_seq_reused",
        "unauthenticated",
        "no_key",
    ];
    let inherent: Vec<_> = AckReason::ALL.iter().map(|r| r.name()).collect();
    assert_eq!(inherent, reasons);
    assert_eq!(names::<AckReason>(), reasons);
    for r in AckReason::ALL {
        let text = std::format!("{r}");
        assert!(text.len() > 1 && text != "xyzzy", "{r:?}: {text:?}");
    }
    assert_eq!(
        std::format!("{}", AckReason::DelayTooLong),
        "delay longer than the delay line"
    );
    assert_eq!(names::<SafetyEventKind>(), ["zero_command", "disarm"]);
    assert_eq!(
        names::<crate::settings::ErrorPrediction>(),
        ["exponential", "in-flight"]
    );
}

/// `encode_frame` asks for room for the worst case, `max_encoded_len + 1` bytes, and says how
/// much; with exactly that much it fits any payload of that length.
#[test]
fn encode_frame_asks_for_the_worst_case_room() {
    let payload = [7u8; 20]; // no zero: COBS adds one byte, the worst case adds one too
    let needed = cobs::max_encoded_len(payload.len()) + 1;
    let mut short = std::vec![0u8; needed - 1];
    assert_eq!(
        encode_frame(&payload, &mut short),
        Err(ProtocolError::BufferTooSmall {
            needed,
            available: needed - 1
        })
    );
    let mut exact = std::vec![0u8; needed];
    let n = encode_frame(&payload, &mut exact).unwrap();
    assert_eq!((n, exact[n - 1]), (payload.len() + 2, 0));
}

/// An absent `initial_estimate` (an optional array of three f32) must be zero bits in every
/// element: a non-zero byte anywhere in its slot is refused at the offset of the element
/// that holds it, and the slot's bytes all zero decode as `None`.
#[test]
fn an_absent_array_is_zero_in_every_element() {
    let s = HostMessage::StartTrajectory {
        cmd_seq: 3,
        kind: TrajectoryKind::PaperExperiment,
        start_time_us: 5,
        initial_estimate: None,
    };
    let p = host_payload(&s);
    assert_eq!(decode_host(&p), Ok(s));
    // body offsets: the flag at 48, the elements at 49, 53 and 57 (payload = 2 + body)
    assert_eq!(p[2 + 48], 0);
    for (byte, element) in [(49usize, 49usize), (52, 49), (53, 53), (56, 53), (60, 57)] {
        let mut bad = p.clone();
        bad[2 + byte] = 0x3f;
        assert_eq!(
            decode_host(&with_crc(bad)),
            Err(ProtocolError::BadField {
                message_type: 0x12,
                offset: element
            }),
            "byte {byte}"
        );
    }
}

/// The layout of `SetConfig`'s body: groups (the predictor settings, the delay estimation,
/// the blended start) have their fields one level deeper, and the body's own fields after a
/// group are back at depth 0; the layout is empty before a visit and the body's length
/// after.
#[test]
fn a_layout_nests_groups_one_level_and_comes_back() {
    use super::schema::{FieldLayout, Layout, Schema, Zeroed};
    let mut entries: std::vec::Vec<FieldLayout> = std::vec::Vec::new();
    let mut layout = Layout::new(|f: FieldLayout| entries.push(f));
    assert!(layout.is_empty());
    let _ = BoardConfig::zeroed().visit(&mut layout);
    assert!(!layout.is_empty());
    assert_eq!(layout.len(), SET_CONFIG_BODY_LEN - 2); // the body less its cmd_seq (u16)
    let groups = entries.iter().filter(|f| f.group).count();
    assert!(groups >= 3, "{groups} groups");
    let mut inside: Option<usize> = None; // the end offset of the group being walked
    let mut back_at_zero = 0;
    for f in &entries {
        match inside {
            Some(end) if f.offset < end => assert_eq!(f.depth, 1, "{}", f.name),
            _ => {
                assert_eq!(f.depth, 0, "{}", f.name);
                if entries.first().is_some_and(|first| first.offset < f.offset) && !f.group {
                    back_at_zero += 1;
                }
                inside = f.group.then_some(f.offset + f.width);
            }
        }
    }
    assert!(back_at_zero > 0);
}
