//! From the wire to the core: the conversion itself is the core's
//! ([`omniadrc_core::wire_config`]); this module fixes the board's delay-line capacity
//! ([`BOARD_DELAY_CAPACITY`] = 256 samples, 1.28 s at 200 Hz) and keeps the firmware's names.

use omniadrc_core::controller::BOARD_DELAY_CAPACITY;
use omniadrc_core::protocol::{AckReason, BoardConfig, TrajectoryKind};
use omniadrc_core::reference::Reference;

pub use omniadrc_core::wire_config::{BoardSettings, ControllerKind};

/// One of the core's four controllers with the board's delay-line capacity.
pub type BoardController = omniadrc_core::wire_config::AnyController<BOARD_DELAY_CAPACITY>;

/// Checks and converts a received `SetConfig` for this board
/// ([`BoardSettings::from_wire`] with the board's capacity); the refusal reason is the one to
/// acknowledge with.
pub fn settings_from_wire(config: &BoardConfig) -> Result<BoardSettings, AckReason> {
    BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(config).map_err(|e| e.ack_reason())
}

/// The reference of a `StartTrajectory` kind (the core's `From<&TrajectoryKind>`).
pub fn reference_of(kind: &TrajectoryKind) -> Reference {
    Reference::from(kind)
}
