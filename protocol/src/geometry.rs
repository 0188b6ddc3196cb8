//! A rig described by what it is built from: links of a material and a cross-section, and
//! point masses at the joint and the tip. `pendulab_control::inertia` resolves
//! it to the model's [`PendulumParams`](crate::PendulumParams).
//!
//! Frames: each link lies along its own x axis (from its joint), swings in the x–y plane
//! and turns about z, the joint axis. A section's dimensions are taken across the link:
//! `width_m` of a bar lies in the plane of swing (it adds to the inertia about z),
//! `height_m` lies along the joint axis (it adds mass, not lever arm).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};

/// A link's material; each has one typical density, [`Material::density_kg_m3`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    /// Aluminium 6061-T6: 2700 kg/m³ (ASM Aerospace Specification Metals / MatWeb
    /// "Aluminum 6061-T6", 2.70 g/cm³).
    #[serde(rename = "aluminium_6061")]
    Aluminium6061,
    /// Plain carbon steel, AISI 1018: 7870 kg/m³ (MatWeb "AISI 1018 Steel, cold drawn",
    /// 7.87 g/cm³).
    Steel,
    /// Free-cutting brass, UNS C36000: 8500 kg/m³ (MatWeb / Copper Development
    /// Association "C36000", 8.50 g/cm³).
    Brass,
    /// Rigid (unplasticized) PVC: 1380 kg/m³ (MatWeb "Overview of materials for PVC,
    /// Rigid", typical 1.38 g/cm³).
    Pvc,
    /// Cast acrylic, PMMA: 1190 kg/m³ (MatWeb "Overview of materials for Acrylic, Cast",
    /// 1.19 g/cm³).
    Acrylic,
    /// Carbon-fibre/epoxy tube, ~60 % fibre by volume: 1550 kg/m³ (MatWeb "Overview of
    /// materials for Epoxy/Carbon Fiber Composite", typical 1.55 g/cm³). Use it with a
    /// round-tube section.
    CarbonFibreTube,
}

impl Material {
    /// Every material, in the order of the table above.
    pub const ALL: [Material; 6] = [
        Material::Aluminium6061,
        Material::Steel,
        Material::Brass,
        Material::Pvc,
        Material::Acrylic,
        Material::CarbonFibreTube,
    ];

    /// Typical density (kg/m³), with the source named in each variant's doc.
    pub fn density_kg_m3(self) -> f64 {
        match self {
            Material::Aluminium6061 => 2700.0,
            Material::Steel => 7870.0,
            Material::Brass => 8500.0,
            Material::Pvc => 1380.0,
            Material::Acrylic => 1190.0,
            Material::CarbonFibreTube => 1550.0,
        }
    }

    /// The wire name (`aluminium_6061`, …), for help texts and study axes.
    pub fn name(self) -> &'static str {
        match self {
            Material::Aluminium6061 => "aluminium_6061",
            Material::Steel => "steel",
            Material::Brass => "brass",
            Material::Pvc => "pvc",
            Material::Acrylic => "acrylic",
            Material::CarbonFibreTube => "carbon_fibre_tube",
        }
    }
}

/// A link's cross-section, constant along its length, tagged by `shape`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Section {
    /// A solid round rod of diameter d (m).
    SolidRod {
        /// Diameter d (m).
        diameter_m: f64,
    },
    /// A round tube: outer diameter d, wall t, with 0 < t < d/2 (m).
    RoundTube {
        /// Outer diameter d (m).
        outer_diameter_m: f64,
        /// Wall thickness t (m), below d/2 (t = d/2 is a solid rod: say so instead).
        wall_m: f64,
    },
    /// A solid rectangular bar w × h (m).
    RectangularBar {
        /// Width w (m), in the plane of swing: it adds m w²/12 to the inertia about z.
        width_m: f64,
        /// Height h (m), along the joint axis: it adds mass, not inertia about z.
        height_m: f64,
    },
}

impl Section {
    /// The largest dimension across the link (m): checked against the link's length.
    pub fn max_transverse_m(&self) -> f64 {
        match *self {
            Section::SolidRod { diameter_m } => diameter_m,
            Section::RoundTube {
                outer_diameter_m, ..
            } => outer_diameter_m,
            Section::RectangularBar { width_m, height_m } => width_m.max(height_m),
        }
    }
}

/// A uniform link given by its mass: a thin rod (the model's default, I = m l²/3 about
/// its joint).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MassLink {
    /// Mass (kg).
    pub mass_kg: f64,
    /// Length, joint to joint (link 1) or joint to tip (link 2) (m).
    pub length_m: f64,
}

/// A link given by what it is made of: its mass and inertia follow from ρ·A·L.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MaterialLink {
    /// The material (its density).
    pub material: Material,
    /// The cross-section.
    pub section: Section,
    /// Length, joint to joint (link 1) or joint to tip (link 2) (m); the joint axis passes
    /// through the centre of the end section.
    pub length_m: f64,
}

/// One link, either by mass (`{mass_kg, length_m}`) or by material
/// (`{material, section, length_m}`); the fields present say which (untagged).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum LinkSpec {
    /// A thin uniform rod of a given mass.
    Mass(MassLink),
    /// A solid of a material and a section.
    Material(MaterialLink),
}

impl LinkSpec {
    /// The link's length (m).
    pub fn length_m(&self) -> f64 {
        match self {
            LinkSpec::Mass(l) => l.length_m,
            LinkSpec::Material(l) => l.length_m,
        }
    }
}

/// A whole rig: two links, point masses, joint damping and gravity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RigSpec {
    /// Link 1, from the motor at O to joint A.
    pub link1: LinkSpec,
    /// Link 2, from joint A to its free tip.
    pub link2: LinkSpec,
    /// A point mass at joint A carried by link 1's tip: encoder, bearing, housing (kg).
    #[serde(default)]
    pub joint_mass_kg: f64,
    /// A point mass at link 2's free end (kg); it moves link 2's centre of mass outward.
    #[serde(default)]
    pub tip_mass_kg: f64,
    /// Viscous damping at joint O (N·m·s).
    pub d1: f64,
    /// Viscous damping at joint A on ω2 − ω1 (N·m·s).
    pub d2: f64,
    /// Gravitational acceleration (m/s²).
    #[serde(default = "default_g")]
    pub g: f64,
}

fn default_g() -> f64 {
    9.81
}

impl Default for RigSpec {
    /// The paper's Table 1 as thin rods of given mass.
    fn default() -> Self {
        Self {
            link1: LinkSpec::Mass(MassLink {
                mass_kg: 0.3,
                length_m: 0.3,
            }),
            link2: LinkSpec::Mass(MassLink {
                mass_kg: 0.5,
                length_m: 0.3,
            }),
            joint_mass_kg: 0.0,
            tip_mass_kg: 0.0,
            d1: 0.01,
            d2: 0.01,
            g: 9.81,
        }
    }
}

impl Validate for Section {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        let dim = |e: &mut ValidationErrors, n: &str, v: f64| {
            e.range(&f(n), v, Bound::Excl(0.0), Bound::Incl(1.0))
        };
        match *self {
            Section::SolidRod { diameter_m } => dim(e, "diameter_m", diameter_m),
            Section::RoundTube {
                outer_diameter_m,
                wall_m,
            } => {
                let before = e.errors.len();
                dim(e, "outer_diameter_m", outer_diameter_m);
                dim(e, "wall_m", wall_m);
                if e.errors.len() == before && wall_m >= outer_diameter_m / 2.0 {
                    e.push(
                        f("wall_m"),
                        "must be < outer_diameter_m / 2 (a tube has a bore; use solid_rod)",
                    );
                }
            }
            Section::RectangularBar { width_m, height_m } => {
                dim(e, "width_m", width_m);
                dim(e, "height_m", height_m);
            }
        }
    }
}

impl Validate for LinkSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        match self {
            LinkSpec::Mass(l) => {
                e.range(
                    &f("mass_kg"),
                    l.mass_kg,
                    Bound::Excl(0.0),
                    Bound::Incl(1000.0),
                );
                e.range(
                    &f("length_m"),
                    l.length_m,
                    Bound::Excl(0.0),
                    Bound::Incl(100.0),
                );
            }
            LinkSpec::Material(l) => {
                let before = e.errors.len();
                l.section.validate_into(&f("section"), e);
                e.range(
                    &f("length_m"),
                    l.length_m,
                    Bound::Excl(0.0),
                    Bound::Incl(100.0),
                );
                // The model is of slender links swinging in a plane: a section wider than
                // the link is long is a disc, not a link.
                if e.errors.len() == before && l.section.max_transverse_m() >= l.length_m {
                    e.push(
                        f("section"),
                        "must be narrower than length_m (a slender link, not a disc)",
                    );
                }
            }
        }
    }
}

impl Validate for RigSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        self.link1.validate_into(&f("link1"), e);
        self.link2.validate_into(&f("link2"), e);
        e.range(
            &f("joint_mass_kg"),
            self.joint_mass_kg,
            Bound::Incl(0.0),
            Bound::Incl(1000.0),
        );
        e.range(
            &f("tip_mass_kg"),
            self.tip_mass_kg,
            Bound::Incl(0.0),
            Bound::Incl(1000.0),
        );
        e.range(&f("d1"), self.d1, Bound::Incl(0.0), Bound::Incl(1000.0));
        e.range(&f("d2"), self.d2, Bound::Incl(0.0), Bound::Incl(1000.0));
        e.range(&f("g"), self.g, Bound::Excl(0.0), Bound::Incl(100.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_link_forms_parse_and_unknown_fields_are_rejected() {
        let rig: RigSpec = serde_json::from_str(
            r#"{"link1":{"mass_kg":0.3,"length_m":0.3},
                "link2":{"material":"aluminium_6061",
                         "section":{"shape":"round_tube","outer_diameter_m":0.02,"wall_m":0.002},
                         "length_m":0.3},
                "tip_mass_kg":0.05,"d1":0.01,"d2":0.01}"#,
        )
        .unwrap();
        assert!(matches!(rig.link1, LinkSpec::Mass(_)));
        let LinkSpec::Material(l2) = rig.link2 else {
            panic!("link2 is a material link")
        };
        assert_eq!(l2.material, Material::Aluminium6061);
        assert_eq!(rig.g, 9.81);
        assert!(rig.validate().is_ok());
        let back: RigSpec = serde_json::from_str(&serde_json::to_string(&rig).unwrap()).unwrap();
        assert_eq!(back, rig);

        // A misspelt field matches neither link form.
        assert!(serde_json::from_str::<LinkSpec>(r#"{"mass_kg":0.3,"lenght_m":0.3}"#).is_err());
        let e = serde_json::from_str::<Section>(r#"{"shape":"solid_rod","diameter":0.01}"#)
            .unwrap_err();
        assert!(e.to_string().contains("unknown field `diameter`"), "{e}");
        let e = serde_json::from_str::<Material>(r#""wood""#).unwrap_err();
        assert!(e.to_string().contains("unknown variant `wood`"), "{e}");
    }

    #[test]
    fn rules_name_the_field() {
        let mut rig = RigSpec {
            link2: LinkSpec::Material(MaterialLink {
                material: Material::Steel,
                section: Section::RoundTube {
                    outer_diameter_m: 0.02,
                    wall_m: 0.01,
                },
                length_m: 0.3,
            }),
            tip_mass_kg: -1.0,
            ..RigSpec::default()
        };
        let err = rig.validate().unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["link2.section.wall_m", "tip_mass_kg"]);
        rig.tip_mass_kg = 0.0;
        rig.link2 = LinkSpec::Material(MaterialLink {
            material: Material::Pvc,
            section: Section::RectangularBar {
                width_m: 0.4,
                height_m: 0.01,
            },
            length_m: 0.3,
        });
        let err = rig.validate().unwrap_err();
        assert_eq!(err.errors[0].field, "link2.section");
        assert!(RigSpec::default().validate().is_ok());
    }

    #[test]
    fn density_table_is_physical_and_names_round_trip() {
        for m in Material::ALL {
            let d = m.density_kg_m3();
            assert!((900.0..10_000.0).contains(&d), "{m:?}");
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(json, format!("\"{}\"", m.name()));
        }
    }
}
