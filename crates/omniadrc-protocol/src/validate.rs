//! Pose acceptance on the board: decoding accepts any bit pattern, this decides whether a
//! decoded [`PoseSample`] may be used by the controller, and why not (the board counts
//! [`PoseRejection::is_stale`] ones as `stale_poses`, the others as `rejected_poses`).

use super::message::PoseSample;

/// Range limits for pose fields. A pose outside them is [`PoseRejection::OutOfRange`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseLimits {
    /// Largest accepted |x|, m.
    pub max_abs_x: f32,
    /// Largest accepted |y|, m.
    pub max_abs_y: f32,
    /// Largest accepted |ψ|, rad. Continuous (unwrapped) headings are allowed, so this is
    /// generous: 1000 rad ≈ 159 turns, where an `f32` still resolves 6·10⁻⁵ rad.
    pub max_abs_psi: f32,
}

impl PoseLimits {
    /// |x|, |y| ≤ 100 m, |ψ| ≤ 1000 rad.
    pub const DEFAULT: PoseLimits = PoseLimits {
        max_abs_x: 100.0,
        max_abs_y: 100.0,
        max_abs_psi: 1000.0,
    };
}

impl Default for PoseLimits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Why a pose sample is not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PoseRejection {
    /// Same `seq` as the last used sample (a duplicated frame).
    Duplicate,
    /// `seq` lower than the last used sample's, or `host_time_us` earlier (reordered frame).
    Older,
    /// x, y or ψ is NaN or infinite in a sample marked valid.
    NonFinite,
    /// x, y or ψ outside the [`PoseLimits`].
    OutOfRange,
    /// `seq` more than [`MAX_SEQ_STEP`] past the last used sample, or `host_time_us` more
    /// than [`MAX_TIME_STEP_US`] past it: no host of this session sent it (a corrupted or
    /// forged frame), and taking it would make every later sample look older.
    Implausible,
}

/// Largest accepted step of `seq` over the last used sample: 65,536 samples, 5.5 minutes at
/// 200 Hz. A larger step is [`PoseRejection::Implausible`].
pub const MAX_SEQ_STEP: u32 = 1 << 16;
/// Largest accepted step of `host_time_us` over the last used sample, µs (60 s). A host that
/// pauses longer than this (the board has long disarmed) opens a new session.
pub const MAX_TIME_STEP_US: u64 = 60_000_000;

impl PoseRejection {
    /// True for [`Duplicate`](Self::Duplicate) and [`Older`](Self::Older) (counted as
    /// `stale_poses`); false for field errors (counted as `rejected_poses`).
    pub const fn is_stale(&self) -> bool {
        matches!(self, Self::Duplicate | Self::Older)
    }
}

impl core::fmt::Display for PoseRejection {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Duplicate => "duplicate pose sample",
            Self::Older => "pose sample older than the last one used",
            Self::NonFinite => "non-finite pose field",
            Self::OutOfRange => "pose field out of range",
            Self::Implausible => "pose sequence number or time implausibly far ahead",
        })
    }
}

/// How an accepted sample is used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PoseUse {
    /// A measurement: the step runs with `measured = Some(pose)`.
    Measured,
    /// The subject is occluded (`valid = false`): the step runs with `measured = None`; the
    /// fields are not looked at.
    Occluded,
}

/// Field checks of one sample: an occluded sample is always [`PoseUse::Occluded`]; a valid one
/// must have finite x, y, ψ within `limits`.
pub fn validate_pose(pose: &PoseSample, limits: &PoseLimits) -> Result<PoseUse, PoseRejection> {
    if !pose.valid {
        return Ok(PoseUse::Occluded);
    }
    if !(pose.x.is_finite() && pose.y.is_finite() && pose.psi.is_finite()) {
        return Err(PoseRejection::NonFinite);
    }
    if libm::fabsf(pose.x) > limits.max_abs_x
        || libm::fabsf(pose.y) > limits.max_abs_y
        || libm::fabsf(pose.psi) > limits.max_abs_psi
    {
        return Err(PoseRejection::OutOfRange);
    }
    Ok(PoseUse::Measured)
}

/// The board's pose gate: ordering (strictly increasing `seq`, non-decreasing `host_time_us`),
/// plausibility (`seq` at most [`MAX_SEQ_STEP`] and time at most [`MAX_TIME_STEP_US`] ahead of
/// the last used sample, so one absurd frame, `seq` near 2³² say, cannot lock the gate), plus
/// [`validate_pose`]. Only accepted samples (measured or occluded) advance the gate, so a
/// rejected sample cannot block the next good one. Sequence numbers do not wrap (2³² samples
/// at 200 Hz is 248 days); a host that restarts its numbering needs the gate [`reset`]
/// (the board's supervisor resets it on `Hello` and on `Arm`).
///
/// [`reset`]: PoseGate::reset
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseGate {
    /// The field limits.
    pub limits: PoseLimits,
    last: Option<(u32, u64)>,
}

impl PoseGate {
    /// A gate that accepts any first sample.
    pub const fn new(limits: PoseLimits) -> Self {
        Self { limits, last: None }
    }

    /// Forgets the last accepted sample.
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// `(seq, host_time_us)` of the last accepted sample.
    pub const fn last(&self) -> Option<(u32, u64)> {
        self.last
    }

    /// Checks ordering then fields; on success records the sample as the last accepted.
    pub fn check(&mut self, pose: &PoseSample) -> Result<PoseUse, PoseRejection> {
        if let Some((seq, time)) = self.last {
            if pose.seq == seq {
                return Err(PoseRejection::Duplicate);
            }
            if pose.seq < seq || pose.host_time_us < time {
                return Err(PoseRejection::Older);
            }
            if pose.seq - seq > MAX_SEQ_STEP || pose.host_time_us - time > MAX_TIME_STEP_US {
                return Err(PoseRejection::Implausible);
            }
        }
        let used = validate_pose(pose, &self.limits)?;
        self.last = Some((pose.seq, pose.host_time_us));
        Ok(used)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pose(seq: u32, t: u64, x: f32, y: f32, psi: f32, valid: bool) -> PoseSample {
        PoseSample {
            seq,
            host_time_us: t,
            x,
            y,
            psi,
            valid,
        }
    }

    #[test]
    fn an_absurd_seq_or_time_is_implausible_and_does_not_lock_the_gate() {
        let mut g = PoseGate::new(PoseLimits::DEFAULT);
        assert_eq!(
            g.check(&pose(10, 1_000, 0.0, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            g.check(&pose(0xFFFF_FFFE, 2_000, 0.0, 0.0, 0.0, true)),
            Err(PoseRejection::Implausible)
        );
        assert_eq!(
            g.check(&pose(11, u64::MAX - 1, 0.0, 0.0, 0.0, true)),
            Err(PoseRejection::Implausible)
        );
        assert!(!PoseRejection::Implausible.is_stale());
        // the real host's next samples still pass, right at the limits too
        assert_eq!(
            g.check(&pose(11, 6_000, 0.0, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            g.check(&pose(
                11 + MAX_SEQ_STEP,
                6_000 + MAX_TIME_STEP_US,
                0.0,
                0.0,
                0.0,
                true
            )),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            g.check(&pose(
                12 + 2 * MAX_SEQ_STEP,
                7_000 + MAX_TIME_STEP_US,
                0.0,
                0.0,
                0.0,
                true
            )),
            Err(PoseRejection::Implausible)
        );
        // A time step one µs past the limit, the seq step 1, from a late base (a ratio of the
        // two times would pass it): implausible; exactly at the limit it passes.
        let base = 6_000 + MAX_TIME_STEP_US;
        assert_eq!(
            g.check(&pose(
                12 + MAX_SEQ_STEP,
                base + MAX_TIME_STEP_US + 1,
                0.0,
                0.0,
                0.0,
                true
            )),
            Err(PoseRejection::Implausible)
        );
        assert_eq!(
            g.check(&pose(
                12 + MAX_SEQ_STEP,
                base + MAX_TIME_STEP_US,
                0.0,
                0.0,
                0.0,
                true
            )),
            Ok(PoseUse::Measured)
        );
    }

    #[test]
    fn field_checks() {
        let l = PoseLimits::DEFAULT;
        assert_eq!(
            validate_pose(&pose(0, 0, 1.0, -2.0, 3.0, true), &l),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            validate_pose(&pose(0, 0, 100.0, -100.0, -1000.0, true), &l),
            Ok(PoseUse::Measured)
        );
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            assert_eq!(
                validate_pose(&pose(0, 0, bad, 0.0, 0.0, true), &l),
                Err(PoseRejection::NonFinite)
            );
            assert_eq!(
                validate_pose(&pose(0, 0, 0.0, bad, 0.0, true), &l),
                Err(PoseRejection::NonFinite)
            );
            assert_eq!(
                validate_pose(&pose(0, 0, 0.0, 0.0, bad, true), &l),
                Err(PoseRejection::NonFinite)
            );
            // Occluded samples are not looked at.
            assert_eq!(
                validate_pose(&pose(0, 0, bad, bad, bad, false), &l),
                Ok(PoseUse::Occluded)
            );
        }
        assert_eq!(
            validate_pose(&pose(0, 0, 100.5, 0.0, 0.0, true), &l),
            Err(PoseRejection::OutOfRange)
        );
        assert_eq!(
            validate_pose(&pose(0, 0, 0.0, -101.0, 0.0, true), &l),
            Err(PoseRejection::OutOfRange)
        );
        assert_eq!(
            validate_pose(&pose(0, 0, 0.0, 0.0, 1001.0, true), &l),
            Err(PoseRejection::OutOfRange)
        );
    }

    #[test]
    fn gate_orders_and_does_not_advance_on_rejection() {
        let mut g = PoseGate::new(PoseLimits::DEFAULT);
        assert_eq!(
            g.check(&pose(10, 1000, 0.0, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            g.check(&pose(10, 1000, 0.0, 0.0, 0.0, true)),
            Err(PoseRejection::Duplicate)
        );
        assert_eq!(
            g.check(&pose(9, 1100, 0.0, 0.0, 0.0, true)),
            Err(PoseRejection::Older)
        );
        assert_eq!(
            g.check(&pose(11, 999, 0.0, 0.0, 0.0, true)),
            Err(PoseRejection::Older)
        );
        // A rejected field error does not advance the gate: seq 12 is still usable after.
        assert_eq!(
            g.check(&pose(12, 1200, f32::NAN, 0.0, 0.0, true)),
            Err(PoseRejection::NonFinite)
        );
        assert_eq!(g.last(), Some((10, 1000)));
        assert_eq!(
            g.check(&pose(12, 1200, 0.1, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            g.check(&pose(13, 1205, f32::NAN, 0.0, 0.0, false)),
            Ok(PoseUse::Occluded)
        );
        assert_eq!(
            g.check(&pose(13, 1210, 0.0, 0.0, 0.0, true)),
            Err(PoseRejection::Duplicate)
        );
        assert!(PoseRejection::Duplicate.is_stale() && PoseRejection::Older.is_stale());
        assert!(!PoseRejection::NonFinite.is_stale() && !PoseRejection::OutOfRange.is_stale());
        g.reset();
        assert_eq!(
            g.check(&pose(0, 0, 0.0, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
    }

    #[test]
    fn a_newer_seq_with_the_same_host_time_is_used() {
        // Two motion-capture frames can carry one timestamp (a host clock of coarse
        // resolution): the later seq is a new sample, not an older one.
        let mut g = PoseGate::new(PoseLimits::DEFAULT);
        assert_eq!(
            g.check(&pose(5, 7000, 0.0, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
        assert_eq!(
            g.check(&pose(6, 7000, 0.1, 0.0, 0.0, true)),
            Ok(PoseUse::Measured)
        );
        assert_eq!(g.last(), Some((6, 7000)));
    }

    #[test]
    fn every_rejection_has_its_own_text() {
        let all = [
            PoseRejection::Duplicate,
            PoseRejection::Older,
            PoseRejection::NonFinite,
            PoseRejection::OutOfRange,
            PoseRejection::Implausible,
        ];
        let texts: Vec<String> = all.iter().map(|r| format!("{r}")).collect();
        for (r, t) in all.iter().zip(&texts) {
            assert!(t.len() > 10, "{r:?} has no text");
        }
        for i in 0..all.len() {
            for j in i + 1..all.len() {
                assert_ne!(texts[i], texts[j]);
            }
        }
        assert_eq!(texts[0], "duplicate pose sample");
    }

    proptest! {
        #![proptest_config(crate::tests::cases(2000))]

        /// Whatever arrives (any bits, any order, duplicates), the poses the gate lets through
        /// as measurements are finite, within the limits, and strictly increasing in seq.
        #[test]
        fn gate_never_lets_bad_or_stale_poses_through(
            samples in proptest::collection::vec(
                (0u32..40, 0u64..40, any::<u32>(), any::<u32>(), any::<u32>(), any::<bool>(),
                 any::<bool>()), 0..80)
        ) {
            let mut g = PoseGate::new(PoseLimits::DEFAULT);
            let mut last: Option<(u32, u64)> = None;
            for (seq, t, x, y, psi, valid, raw) in samples {
                let f = |b: u32| if raw { f32::from_bits(b) } else { (b % 4001) as f32 / 20.0 - 100.0 };
                let p = pose(seq, t, f(x), f(y), f(psi), valid);
                if let Ok(u) = g.check(&p) {
                    if let Some((s, tt)) = last {
                        prop_assert!(p.seq > s && p.host_time_us >= tt);
                    }
                    last = Some((p.seq, p.host_time_us));
                    prop_assert_eq!(u == PoseUse::Measured, p.valid);
                    if u == PoseUse::Measured {
                        prop_assert!(p.x.is_finite() && p.y.is_finite() && p.psi.is_finite());
                        prop_assert!(p.x.abs() <= 100.0 && p.y.abs() <= 100.0 && p.psi.abs() <= 1000.0);
                    }
                }
            }
        }
    }
}
