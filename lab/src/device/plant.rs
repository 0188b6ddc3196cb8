//! [`DevicePlant`]: a rig behind a [`DeviceLink`] as the loop's [`Plant`].
//!
//! The hot path, written where it lives: [`Plant::measure`] is a seqlock read of the
//! latest measurement, two `Instant` comparisons, two status bits and a few relaxed atomic
//! loads (CRC counter, last frame time); [`Plant::apply`] is a seqlock write and an
//! unpark. Neither takes a lock, allocates or waits; the status mutex is read only once a
//! measurement carries the `FAULT` flag, and then the run ends anyway. Every fault is an
//! error the loop turns into an end with zero torque and a `Disable` ([`Plant::disarm`]):
//! a stale measurement, a silent link, a CRC burst, the device's own fault (with or
//! without its code) or a device that is no longer enabled is never a hang.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use pendulab_control::plant::{Measurement, Plant, PlantError};
use pendulab_protocol::device::status;

use super::{Calibration, DeviceLink, StampedMeasurement};

/// The window over which CRC errors count as one burst.
pub const CRC_WINDOW: Duration = Duration::from_millis(100);

/// The fault a run ends with when the status says `FAULT` and no `Fault` frame told why.
pub const CODE_NOT_RECEIVED: &str = "code not received";

/// The fault a run ends with when a measurement during it is not `ENABLED`.
pub const NOT_ENABLED: &str = "not enabled (the device restarted or was disabled)";

/// What a device plant needs besides its link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DevicePlantOptions {
    /// A measurement older than this ends the run.
    pub max_age: Duration,
    /// This many CRC errors within [`CRC_WINDOW`] end the run.
    pub crc_burst: u64,
}

impl Default for DevicePlantOptions {
    fn default() -> Self {
        Self {
            max_age: Duration::from_millis(20),
            crc_burst: 10,
        }
    }
}

/// A rig as a [`Plant`]: angles from the device's counts (no true state: the EKF is the
/// velocity estimate), torque commands to it.
pub struct DevicePlant {
    link: Arc<DeviceLink>,
    cal: Calibration,
    options: DevicePlantOptions,
    /// The step the next command is for. The `Plant` trait passes no k: the loop applies
    /// exactly once per period, so counting here keeps the trait free of device concerns.
    k: u64,
    /// The sequence number of the measurement the previous period used.
    last_seq: Option<u32>,
    /// The previous period's angles, held when no new measurement arrived.
    last_y: [f64; 2],
    /// When the measurement behind `last_y` arrived (its age is checked while it is held).
    last_received: Instant,
    /// Start of the current CRC window and the link's CRC count then.
    crc_window: (Instant, u64),
    /// Periods that saw no new measurement (the device's 1 kHz drifts against the
    /// shard's grid); shared with the device registry, which shows it.
    held: Arc<AtomicU64>,
}

impl std::fmt::Debug for DevicePlant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DevicePlant")
            .field("link", &self.link)
            .field("k", &self.k)
            .finish_non_exhaustive()
    }
}

impl DevicePlant {
    /// A plant over an open, enabled link, starting from `first`, a measurement already
    /// seen on it; `held` counts the periods without a new measurement.
    pub fn new(
        link: Arc<DeviceLink>,
        cal: Calibration,
        options: DevicePlantOptions,
        first: StampedMeasurement,
        held: Arc<AtomicU64>,
    ) -> Self {
        let crc = link.crc_errors();
        Self {
            link,
            last_seq: Some(first.measurement.seq),
            last_y: cal.angles_rad(first.measurement.counts),
            last_received: first.received,
            cal,
            options,
            k: 0,
            crc_window: (Instant::now(), crc),
            held,
        }
    }

    fn ms(d: Duration) -> f64 {
        d.as_secs_f64() * 1e3
    }

    /// Ends the run on a CRC burst: at least `crc_burst` errors in the current window.
    #[inline]
    fn check_crc(&mut self, now: Instant) -> Result<(), PlantError> {
        let crc = self.link.crc_errors();
        let (start, at_start) = self.crc_window;
        let burst = crc.saturating_sub(at_start);
        if burst >= self.options.crc_burst {
            return Err(PlantError::Corrupt(format!(
                "{burst} CRC errors within {} ms (limit {})",
                CRC_WINDOW.as_millis(),
                self.options.crc_burst
            )));
        }
        if now.saturating_duration_since(start) >= CRC_WINDOW {
            self.crc_window = (now, crc);
        }
        Ok(())
    }
}

impl Plant for DevicePlant {
    #[inline]
    fn measure(&mut self) -> Result<Measurement, PlantError> {
        let now = Instant::now();
        self.check_crc(now)?;
        let max = self.options.max_age;
        // `None`: the slot was being rewritten throughout the bounded read (its writer,
        // the link's reader thread, preempted mid-write): nothing new this period.
        let latest = self.link.latest();
        let received = latest.map_or(self.last_received, |m| m.received);
        let age = now.saturating_duration_since(received);
        if age > max {
            // Nothing at all arrives: the link is gone; heartbeats still echo: the device
            // stopped measuring.
            let silent = self.link.last_seen_age().unwrap_or(age);
            return Err(if silent > max {
                PlantError::Link(format!(
                    "no frame for {:.1} ms (max measurement age {:.0} ms)",
                    Self::ms(silent),
                    Self::ms(max)
                ))
            } else {
                PlantError::Stale(format!(
                    "the latest is {:.1} ms old (max {:.0} ms)",
                    Self::ms(age),
                    Self::ms(max)
                ))
            });
        }
        let Some(meas) = latest.map(|m| m.measurement) else {
            self.held.fetch_add(1, Ordering::Relaxed);
            return Ok(Measurement {
                y: self.last_y,
                x_true: None,
            });
        };
        if meas.status & status::FAULT != 0 {
            // The status mutex, only now: the run ends with this error. Without the code
            // the run still ends now; the link holds its Disable until the device's repeat
            // brings the code to the device's record (DEVICE.md, "Faults").
            let why = self
                .link
                .status()
                .fault
                .map(|f| f.code.to_string())
                .unwrap_or_else(|| CODE_NOT_RECEIVED.into());
            return Err(PlantError::Refused(why));
        }
        if meas.status & status::ENABLED == 0 {
            // Disarmed without a fault while the run drives it: a device that restarted
            // (power-up is disabled) or another host's Disable. Its torque is zero now.
            return Err(PlantError::Refused(NOT_ENABLED.into()));
        }
        if self.last_seq == Some(meas.seq) {
            self.held.fetch_add(1, Ordering::Relaxed);
        } else {
            self.last_seq = Some(meas.seq);
            self.last_y = self.cal.angles_rad(meas.counts);
            self.last_received = received;
        }
        Ok(Measurement {
            y: self.last_y,
            x_true: None,
        })
    }

    #[inline]
    fn apply(&mut self, u_nm: f64) -> Result<(), PlantError> {
        self.link
            .send_command(self.k, self.cal.torque_to_device(u_nm));
        self.k += 1;
        Ok(())
    }

    fn kind(&self) -> &'static str {
        "device"
    }

    fn disarm(&mut self) -> Result<(), PlantError> {
        self.link
            .disable()
            .map_err(|e| PlantError::Link(e.to_string()))
    }
}

impl Drop for DevicePlant {
    /// However the plant goes (a run's end, a start that failed after enabling), the motor
    /// is disarmed; a second `Disable` after [`Plant::disarm`] is harmless.
    fn drop(&mut self) {
        let _ = self.link.disable();
    }
}
