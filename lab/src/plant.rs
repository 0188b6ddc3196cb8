//! Which plant a session drives. Sessions hold a `Box<dyn Plant>` and never know which.

use pendulab_control::plant::{Plant, SimPlant};
use pendulab_protocol::device::{HOST_FEED_INTERVAL_MS, WATCHDOG_TIMEOUT_MS};
use pendulab_protocol::rig::PlantSpec;
use pendulab_protocol::{RunConfig, ValidationErrors};

use crate::devices::Devices;
use crate::error::LabError;

/// The plant kinds a session may ask for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlantKind {
    /// The nonlinear model integrated by RK4, with seeded sensor noise.
    Simulated,
    /// A registered rig (its id in [`Devices`]), over its device link.
    Device(String),
}

impl PlantKind {
    /// Every kind's wire name.
    pub const NAMES: [&'static str; 2] = ["simulated", "device"];

    /// Parses a stored name ([`PlantKind::stored_name`]): `simulated` or `device:ID`.
    pub fn parse(s: &str) -> Option<PlantKind> {
        match s {
            "simulated" => Some(PlantKind::Simulated),
            _ => s
                .strip_prefix("device:")
                .filter(|id| !id.is_empty())
                .map(|id| PlantKind::Device(id.to_string())),
        }
    }

    /// The kind a `CreateSession.plant` asks for (`None`: simulated); errors name `plant`.
    pub fn from_spec(spec: Option<&PlantSpec>) -> Result<PlantKind, LabError> {
        let names = || format!("must be one of: {}", PlantKind::NAMES.join(", "));
        match spec {
            None => Ok(PlantKind::Simulated),
            Some(PlantSpec::Name(n)) if n == "simulated" => Ok(PlantKind::Simulated),
            Some(PlantSpec::Name(n)) if n == "device" => Err(LabError::invalid(
                "plant",
                "a device session names its device: {\"kind\":\"device\",\"device\":ID}",
            )),
            Some(PlantSpec::Name(_)) => Err(LabError::invalid("plant", names())),
            Some(PlantSpec::Object(o)) => match (o.kind.as_str(), &o.device) {
                ("simulated", None) => Ok(PlantKind::Simulated),
                ("simulated", Some(_)) => Err(LabError::invalid(
                    "plant.device",
                    "only a device plant names a device",
                )),
                ("device", Some(d)) => Ok(PlantKind::Device(d.clone())),
                ("device", None) => Err(LabError::invalid(
                    "plant.device",
                    "required for kind device",
                )),
                _ => Err(LabError::invalid("plant.kind", names())),
            },
        }
    }

    /// The wire name.
    pub fn as_str(&self) -> &'static str {
        match self {
            PlantKind::Simulated => "simulated",
            PlantKind::Device(_) => "device",
        }
    }

    /// The name the store keeps (`device:ID` for a rig).
    pub fn stored_name(&self) -> String {
        match self {
            PlantKind::Simulated => "simulated".into(),
            PlantKind::Device(id) => format!("device:{id}"),
        }
    }

    /// The device it drives, if it is a rig.
    pub fn device(&self) -> Option<&str> {
        match self {
            PlantKind::Simulated => None,
            PlantKind::Device(id) => Some(id),
        }
    }

    /// Whether a late loop may replay lost periods: a simulated plant's time is k·Ts, so it
    /// may; a rig's time is the world's, so a missed period is gone (and counted).
    pub fn catches_up(&self) -> bool {
        match self {
            PlantKind::Simulated => true,
            PlantKind::Device(_) => false,
        }
    }

    /// What this plant asks of a configuration beyond its own validation: a rig has no
    /// true state (the EKF is the velocity estimate), runs in real time, and is commanded
    /// at least every host feed interval (DEVICE.md): while a run streams commands they
    /// alone feed the device's watchdog, whose timeout may be as short as twice that.
    pub fn check(&self, cfg: &RunConfig, real_time_factor: f64) -> Result<(), LabError> {
        if let PlantKind::Device(_) = self {
            let mut e = ValidationErrors::new();
            if cfg.controller.uses_true_state() {
                e.push(
                    "controller",
                    format!(
                        "a device session cannot use a controller that reads the true state \
                         ({}): a rig has no true state, only encoder angles; use an \
                         estimator (lqg, or pole placement with use_true_state false), whose \
                         EKF estimates the velocities",
                        cfg.controller.kind()
                    ),
                );
            }
            if real_time_factor != 1.0 {
                e.push(
                    "real_time_factor",
                    "must be 1 for a device session: a rig runs in real time",
                );
            }
            if cfg.plant.is_some() {
                e.push(
                    "plant",
                    "must be absent for a device session: a rig is its own truth (a plant \
                     block is what a simulation integrates)",
                );
            }
            if !cfg.disturbance.is_empty() {
                e.push(
                    "disturbance",
                    "must be empty for a device session: only a simulated plant applies \
                     torque pulses",
                );
            }
            let feed_s = f64::from(HOST_FEED_INTERVAL_MS) / 1e3;
            if cfg.loop_.ts > feed_s + 1e-12 {
                e.push(
                    "loop.ts",
                    format!(
                        "must be at most {feed_s} s for a device session: each period's \
                         command feeds the device's watchdog, which may trip after {} ms \
                         (DEVICE.md)",
                        WATCHDOG_TIMEOUT_MS.start()
                    ),
                );
            }
            e.into_result()?;
        }
        Ok(())
    }

    /// A fresh plant for a run of `cfg`: a simulation at the initial state, or the rig
    /// readied by [`Devices::prepare`]. Blocking for a rig (bounded): call it on a
    /// blocking thread.
    pub fn build(&self, cfg: &RunConfig, devices: &Devices) -> Result<Box<dyn Plant>, LabError> {
        match self {
            PlantKind::Simulated => Ok(Box::new(SimPlant::new(cfg))),
            PlantKind::Device(id) => Ok(Box::new(devices.prepare(id, cfg.loop_.ts)?)),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use pendulab_protocol::rig::PlantObject;

    #[test]
    fn the_string_form_and_the_object_form_parse() {
        assert_eq!(PlantKind::from_spec(None).unwrap(), PlantKind::Simulated);
        assert_eq!(
            PlantKind::from_spec(Some(&"simulated".into())).unwrap(),
            PlantKind::Simulated
        );
        let dev = PlantSpec::Object(PlantObject {
            kind: "device".into(),
            device: Some("d1".into()),
        });
        assert_eq!(
            PlantKind::from_spec(Some(&dev)).unwrap(),
            PlantKind::Device("d1".into())
        );
        assert!(!PlantKind::Device("d1".into()).catches_up());
        for kind in [PlantKind::Simulated, PlantKind::Device("d1".into())] {
            assert_eq!(PlantKind::parse(&kind.stored_name()), Some(kind));
        }
        assert_eq!(PlantKind::parse("device:"), None);
        let bad = PlantSpec::Object(PlantObject {
            kind: "device".into(),
            device: None,
        });
        let e = PlantKind::from_spec(Some(&bad)).unwrap_err().to_string();
        assert!(e.contains("plant.device"), "{e}");
    }

    #[test]
    fn a_rig_refuses_a_true_state_controller_naming_controller() {
        let mut cfg = pendulab_protocol::presets::table1();
        let rig = PlantKind::Device("d1".into());
        rig.check(&cfg, 1.0).unwrap();
        cfg.controller = serde_json::from_str(r#"{"kind":"lqr"}"#).unwrap();
        let LabError::Invalid(e) = rig.check(&cfg, 1.0).unwrap_err() else {
            panic!("not a validation error")
        };
        assert_eq!(e.errors[0].field, "controller");
        assert!(e.errors[0].message.contains("no true state"));
        PlantKind::Simulated.check(&cfg, 2.0).unwrap();
    }

    #[test]
    fn a_rig_is_its_own_truth_and_refuses_a_plant_block_and_pulses() {
        let mut cfg = pendulab_protocol::presets::table1();
        cfg.set("plant.d1", -0.05).unwrap();
        let rig = PlantKind::Device("d1".into());
        let LabError::Invalid(e) = rig.check(&cfg, 1.0).unwrap_err() else {
            panic!("not a validation error")
        };
        let fields: Vec<_> = e.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["plant"]);
        PlantKind::Simulated.check(&cfg, 1.0).unwrap();
        cfg.plant = None;
        cfg.disturbance.pulses.push(pendulab_protocol::TorquePulse {
            joint: pendulab_protocol::Joint::A,
            amplitude_nm: 1.0,
            center_s: 1.0,
            width_s: 0.1,
        });
        let LabError::Invalid(e) = rig.check(&cfg, 1.0).unwrap_err() else {
            panic!("not a validation error")
        };
        assert_eq!(e.errors[0].field, "disturbance");
        PlantKind::Simulated.check(&cfg, 1.0).unwrap();
    }

    #[test]
    fn a_rig_is_commanded_at_least_every_host_feed_interval() {
        let mut cfg = pendulab_protocol::presets::table1();
        let rig = PlantKind::Device("d1".into());
        cfg.loop_.ts = 0.01;
        rig.check(&cfg, 1.0).unwrap();
        cfg.loop_.ts = 0.02;
        let LabError::Invalid(e) = rig.check(&cfg, 1.0).unwrap_err() else {
            panic!("not a validation error")
        };
        assert_eq!(e.errors[0].field, "loop.ts");
        assert!(e.errors[0].message.contains("at most 0.01 s"), "{e:?}");
        PlantKind::Simulated.check(&cfg, 1.0).unwrap();
    }
}
