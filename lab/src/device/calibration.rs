//! From a device's raw encoder counts to the model's angles, and from the model's torque
//! to the device's.

use std::f64::consts::TAU;

use pendulab_protocol::device::Hello;

/// One encoder: angle = sign · 2π · counts / counts_per_rev + offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCalibration {
    /// Encoder counts per revolution (the device's `Hello` unless overridden); > 0.
    pub counts_per_rev: u32,
    /// The angle at zero counts (rad).
    pub offset_rad: f64,
    /// +1 when counts grow with the model's angle, −1 when they shrink.
    pub sign: f64,
}

/// How a rig's counts and torque map to the model's absolute angles (rad from the
/// horizontal, eq. 1's θ1 and θ2) and motor torque (N·m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Joint O (θ1, the motor) and joint A (θ2).
    pub joints: [JointCalibration; 2],
    /// Joint A's encoder reads link 2 relative to link 1 (it sits on the passive joint), so
    /// θ2 = θ1 + its angle. DEVICE.md specifies this; false only for a rig that measures
    /// link 2 absolutely.
    pub theta2_relative: bool,
    /// +1 when the device's positive torque turns θ1 positive, −1 otherwise.
    pub torque_sign: f64,
    /// The host's torque limit (N·m), never above the device's; commands are clamped to it.
    pub torque_limit_nm: f64,
}

/// Why a calibration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// A rule broken, naming the field.
    #[error("calibration {field}: {rule}")]
    Invalid {
        /// The field, e.g. `joints[1].counts_per_rev`.
        field: String,
        /// The rule it breaks.
        rule: &'static str,
    },
}

impl Calibration {
    /// The device's own counts per revolution and torque limit, zero offsets, positive
    /// signs, θ2's encoder relative to link 1: what the emulator needs as it is.
    pub fn from_hello(hello: &Hello) -> Self {
        let joint = |cpr| JointCalibration {
            counts_per_rev: cpr,
            offset_rad: 0.0,
            sign: 1.0,
        };
        Self {
            joints: [
                joint(hello.counts_per_rev[0]),
                joint(hello.counts_per_rev[1]),
            ],
            theta2_relative: true,
            torque_sign: 1.0,
            torque_limit_nm: f64::from(hello.torque_limit_nm),
        }
    }

    /// Lowers the torque limit to `limit_nm` (never raises it above the device's).
    pub fn with_torque_limit(mut self, limit_nm: f64) -> Self {
        self.torque_limit_nm = self.torque_limit_nm.min(limit_nm);
        self
    }

    /// Checks every rule: counts per revolution > 0, signs ±1, finite offsets, a finite
    /// positive torque limit.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        let bad = |field: String, rule| Err(CalibrationError::Invalid { field, rule });
        for (i, j) in self.joints.iter().enumerate() {
            if j.counts_per_rev == 0 {
                return bad(format!("joints[{i}].counts_per_rev"), "must be > 0");
            }
            if j.sign != 1.0 && j.sign != -1.0 {
                return bad(format!("joints[{i}].sign"), "must be 1 or -1");
            }
            if !j.offset_rad.is_finite() {
                return bad(format!("joints[{i}].offset_rad"), "must be finite");
            }
        }
        if self.torque_sign != 1.0 && self.torque_sign != -1.0 {
            return bad("torque_sign".into(), "must be 1 or -1");
        }
        if !(self.torque_limit_nm.is_finite() && self.torque_limit_nm > 0.0) {
            return bad("torque_limit_nm".into(), "must be finite and > 0");
        }
        Ok(())
    }

    /// The model's [θ1, θ2] (rad, absolute from the horizontal) for a measurement's counts.
    pub fn angles_rad(&self, counts: [i32; 2]) -> [f64; 2] {
        let angle = |j: &JointCalibration, c: i32| {
            j.sign * TAU * f64::from(c) / f64::from(j.counts_per_rev) + j.offset_rad
        };
        let theta1 = angle(&self.joints[0], counts[0]);
        let joint2 = angle(&self.joints[1], counts[1]);
        let theta2 = if self.theta2_relative {
            theta1 + joint2
        } else {
            joint2
        };
        [theta1, theta2]
    }

    /// The torque to send for the model's `u_nm`: signed for the device and clamped to
    /// ±the limit; a non-finite torque is sent as 0 (a controller that diverged must not
    /// drive the motor).
    pub fn torque_to_device(&self, u_nm: f64) -> f32 {
        if !u_nm.is_finite() {
            return 0.0;
        }
        let u = (self.torque_sign * u_nm).clamp(-self.torque_limit_nm, self.torque_limit_nm);
        // In range of f32 by the clamp (the limit came from an f32).
        u as f32
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use std::collections::HashMap;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    fn hello(cpr: [u32; 2]) -> Hello {
        Hello {
            firmware_version: 0,
            device_id: 1,
            counts_per_rev: cpr,
            torque_limit_nm: 2.0,
            max_rate_hz: 1000,
        }
    }

    #[test]
    fn counts_become_absolute_angles_with_the_relative_joint_added() {
        let cal = Calibration::from_hello(&hello([4096, 2000]));
        cal.validate().unwrap();
        // θ1 = π/4 (512 of 4096), link 2 a quarter turn beyond link 1 (500 of 2000).
        let [t1, t2] = cal.angles_rad([512, 500]);
        assert!((t1 - FRAC_PI_4).abs() < 1e-12);
        assert!((t2 - (FRAC_PI_4 + FRAC_PI_2)).abs() < 1e-12);
        // Multi-turn and negative counts.
        let [t1, _] = cal.angles_rad([-4096 - 2048, 0]);
        assert!((t1 + 3.0 * PI).abs() < 1e-12);
        let absolute = Calibration {
            theta2_relative: false,
            ..cal
        };
        assert!((absolute.angles_rad([512, 500])[1] - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn offset_and_sign_apply_per_joint() {
        let mut cal = Calibration::from_hello(&hello([1000, 1000]));
        cal.joints[0] = JointCalibration {
            counts_per_rev: 1000,
            offset_rad: -PI,
            sign: -1.0,
        };
        cal.theta2_relative = false;
        let [t1, t2] = cal.angles_rad([250, 250]);
        assert!((t1 - (-FRAC_PI_2 - PI)).abs() < 1e-12);
        assert!((t2 - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn torque_is_signed_clamped_and_never_nan() {
        let cal = Calibration::from_hello(&hello([4096, 4096])).with_torque_limit(1.5);
        assert_eq!(cal.torque_limit_nm, 1.5);
        // The host cannot raise the device's limit.
        assert_eq!(cal.with_torque_limit(10.0).torque_limit_nm, 1.5);
        assert_eq!(cal.torque_to_device(0.25), 0.25);
        assert_eq!(cal.torque_to_device(9.0), 1.5);
        assert_eq!(cal.torque_to_device(-9.0), -1.5);
        assert_eq!(cal.torque_to_device(f64::NAN), 0.0);
        assert_eq!(cal.torque_to_device(f64::INFINITY), 0.0);
        let flipped = Calibration {
            torque_sign: -1.0,
            ..cal
        };
        assert_eq!(flipped.torque_to_device(0.25), -0.25);
    }

    /// DEVICE.md's `calibration-example NAME` blocks: `key: a b` lines.
    fn device_md_examples() -> Vec<(String, HashMap<String, [f64; 2]>)> {
        const DEVICE_MD: &str = include_str!("../../../protocol/DEVICE.md");
        let tag = "```calibration-example ";
        DEVICE_MD
            .split(tag)
            .skip(1)
            .map(|block| {
                let (name, rest) = block.split_once('\n').unwrap();
                let body = &rest[..rest.find("```").unwrap()];
                let fields = body
                    .lines()
                    .map(|l| {
                        let (key, values) = l.split_once(':').unwrap();
                        let v: Vec<f64> = values
                            .split_whitespace()
                            .map(|x| x.parse().unwrap())
                            .collect();
                        (key.to_string(), [v[0], v[1]])
                    })
                    .collect();
                (name.to_string(), fields)
            })
            .collect()
    }

    #[test]
    fn device_md_calibration_examples_are_what_the_host_computes() {
        let examples = device_md_examples();
        assert!(examples.len() >= 5, "{examples:?}");
        for (name, f) in examples {
            let cpr = f["counts_per_rev"];
            let mut cal = Calibration::from_hello(&hello([cpr[0] as u32, cpr[1] as u32]));
            for (i, joint) in cal.joints.iter_mut().enumerate() {
                joint.offset_rad = f["offset_rad"][i];
                joint.sign = f["sign"][i];
            }
            cal.validate().unwrap();
            let counts = f["counts"].map(|c| c as i32);
            let got = cal.angles_rad(counts);
            let want = f["angles_rad"];
            for (g, w) in got.iter().zip(want) {
                // The document prints 10 decimals.
                assert!((g - w).abs() < 1e-9, "{name}: {got:?} vs {want:?}");
            }
        }
        // Its defaults are the host's: a Hello and nothing else.
        let d = Calibration::from_hello(&hello([4096, 4096]));
        assert_eq!(d.joints.map(|j| (j.offset_rad, j.sign)), [(0.0, 1.0); 2]);
        assert!(d.theta2_relative);
        assert_eq!((d.torque_sign, d.torque_limit_nm), (1.0, 2.0));
        assert_eq!(d.angles_rad([-1024, 0]), [-FRAC_PI_2; 2], "hanging");
    }

    #[test]
    fn bad_calibrations_name_the_field() {
        let good = Calibration::from_hello(&hello([4096, 4096]));
        let mut zero = good;
        zero.joints[1].counts_per_rev = 0;
        let e = zero.validate().unwrap_err().to_string();
        assert!(e.contains("joints[1].counts_per_rev: must be > 0"), "{e}");
        let mut sign = good;
        sign.joints[0].sign = 0.5;
        assert!(sign
            .validate()
            .unwrap_err()
            .to_string()
            .contains("joints[0].sign"));
        let limit = Calibration::from_hello(&hello([1, 1])).with_torque_limit(-1.0);
        assert!(limit
            .validate()
            .unwrap_err()
            .to_string()
            .contains("torque_limit_nm"));
    }
}
