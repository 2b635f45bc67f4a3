//! omniadrc-sim (being written).
