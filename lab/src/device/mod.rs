//! The host side of a device link: where the device is ([`DeviceUrl`]), the link itself
//! ([`DeviceLink`]: its own reader and writer threads, never-block hand-offs to the loop)
//! and the calibration from counts to the model's angles ([`Calibration`]).
//!
//! The wire protocol is `pendulab_protocol::device` (spec: `protocol/DEVICE.md`). Plain
//! std threads: no async runtime.
//!
//! # Layout
//! - [`url`]: `udp://HOST:PORT`, `serial:///dev/ttyACM0?baud=115200`.
//! - [`link`]: [`DeviceLink`]: open, latest measurement, send command, enable, disable,
//!   state, counters, close.
//! - [`calibration`]: counts ↔ radians per joint, torque sign and limit.
//! - [`slot`]: the seqlock the hot path reads and writes through.
//! - [`plant`]: [`DevicePlant`], a link and a calibration as the loop's `Plant`.

pub mod calibration;
pub mod link;
pub mod plant;
pub mod slot;
pub mod url;

pub use calibration::{Calibration, CalibrationError, JointCalibration};
pub use link::{
    DeviceError, DeviceLink, LinkOptions, LinkState, LinkStats, LinkStatus, StampedMeasurement,
    FAULT_CODE_WAIT,
};
pub use plant::{DevicePlant, DevicePlantOptions};
pub use url::{DeviceUrl, DeviceUrlError};

#[cfg(test)]
mod tests;
