//! From what a rig is built of to the model's parameters: link masses, I_O1 and I_G2
//! (paper eqs. 1–5), including joint and tip point masses.
//!
//! Axis: every inertia here is about the joint axis z, perpendicular to the plane of swing
//! (the axis the paper's α1, α2 turn about), either through the joint or through the
//! centre of mass. A link of length L lies along x from its joint; the joint axis passes
//! through the centre of the end section. For a uniform solid of cross-section A with
//! in-plane second moment ∫y² dA = A k² (k the section's radius of gyration about the
//! link's axis, in the plane of swing):
//!
//! ```text
//! I_G = m (L²/12 + k²)            about z through the centre of mass (x = L/2)
//! I_O = I_G + m (L/2)² = m (L²/3 + k²)   parallel axis, about the joint
//! solid rod d:        k² = d²/16
//! round tube d, t:    k² = (d² + d_i²)/16,  d_i = d − 2t
//! rectangular bar w×h k² = w²/12         (w in the plane of swing; h along z adds no arm)
//! ```
//!
//! How the model absorbs point masses. Eqs. (3)–(5) see link 1 only through I_O1 and its
//! gravity torque ½ m1 g l1 cos θ1 (centre of mass at l1/2), and link 2 through m2 (at
//! distance l1 from O), I_G2 and a centre of mass at l2/2 from A. Both are exact for the
//! rigs here once the parameters are read as what the equations use them for:
//! - a joint mass m_A at A (on link 1's tip) adds m_A l1² to I_O1 and m_A g l1 cos θ1 to
//!   the gravity torque; so m1 := m_link1 + 2 m_A (twice the first moment over l1), and
//!   I_O1 is given explicitly. m1 then is an *effective* mass, not what a scale reads.
//! - a tip mass m_T at link 2's end moves the centre of mass to c = (m_link2 L2/2 + m_T L2)/M
//!   with M = m_link2 + m_T. Eqs. (1)–(5) use l2 only as 2 × (distance A → centre of
//!   mass), in m2 l2²/4, ½ m2 l1 l2 and ½ m2 l2 g: so m2 := M, l2 := 2c and I_G2 := the
//!   inertia about the combined centre of mass make every term exact. l2 is then an
//!   *effective* length (the geometric one is kept in [`ResolvedRig::link2_length_m`]).
//!
//! Nothing a planar two-link rigid body can do is lost: the model's parameter set is
//! exactly (first moments, joint-axis inertias), and any rigid link has those.

use pendulab_protocol::geometry::{LinkSpec, RigSpec, Section};
use pendulab_protocol::{PendulumParams, Validate};

use crate::ControlError;

/// Mass properties of one link (with any point mass it carries) in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkInertia {
    /// Total mass (kg).
    pub mass_kg: f64,
    /// Distance from the link's joint to its centre of mass along the link (m).
    pub com_m: f64,
    /// Inertia about z through the centre of mass (kg·m²).
    pub i_com_kg_m2: f64,
    /// Inertia about z through the joint (kg·m²): i_com + mass·com² (parallel axis).
    pub i_joint_kg_m2: f64,
}

/// A rig resolved: the model's parameters and where they came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResolvedRig {
    /// What the model runs with (effective m1 and l2, explicit I_O1 and I_G2).
    pub params: PendulumParams,
    /// Link 1 alone, about O (no joint mass).
    pub link1: LinkInertia,
    /// Link 2 with its tip mass, about A and about the combined centre of mass.
    pub link2: LinkInertia,
    /// Link 2's geometric length (m), which differs from `params.l2` with a tip mass.
    pub link2_length_m: f64,
}

/// Cross-section area (m²).
pub fn section_area(s: &Section) -> f64 {
    use std::f64::consts::PI;
    match *s {
        Section::SolidRod { diameter_m: d } => PI * d * d / 4.0,
        Section::RoundTube {
            outer_diameter_m: d,
            wall_m: t,
        } => {
            let di = d - 2.0 * t;
            PI * (d * d - di * di) / 4.0
        }
        Section::RectangularBar { width_m, height_m } => width_m * height_m,
    }
}

/// k² = ∫y² dA / A (m²): the section's squared radius of gyration in the plane of swing.
pub fn section_gyration_sq(s: &Section) -> f64 {
    match *s {
        Section::SolidRod { diameter_m: d } => d * d / 16.0,
        Section::RoundTube {
            outer_diameter_m: d,
            wall_m: t,
        } => {
            let di = d - 2.0 * t;
            (d * d + di * di) / 16.0
        }
        Section::RectangularBar { width_m, .. } => width_m * width_m / 12.0,
    }
}

/// A uniform link's mass properties: I_G = m(L²/12 + k²), I_joint = m(L²/3 + k²).
pub fn link_inertia(link: &LinkSpec) -> LinkInertia {
    let (m, l, k2) = match link {
        // A link given by mass only is the model's thin rod (k = 0).
        LinkSpec::Mass(s) => (s.mass_kg, s.length_m, 0.0),
        LinkSpec::Material(s) => (
            s.material.density_kg_m3() * section_area(&s.section) * s.length_m,
            s.length_m,
            section_gyration_sq(&s.section),
        ),
    };
    let i_com = m * (l * l / 12.0 + k2);
    LinkInertia {
        mass_kg: m,
        com_m: l / 2.0,
        i_com_kg_m2: i_com,
        i_joint_kg_m2: i_com + m * l * l / 4.0,
    }
}

/// Adds a point mass `m_p` at distance `at_m` from the joint: new centre, inertias.
pub fn with_point_mass(link: &LinkInertia, m_p: f64, at_m: f64) -> LinkInertia {
    let mass = link.mass_kg + m_p;
    let com = (link.mass_kg * link.com_m + m_p * at_m) / mass;
    let i_joint = link.i_joint_kg_m2 + m_p * at_m * at_m;
    LinkInertia {
        mass_kg: mass,
        com_m: com,
        // Parallel axis back from the joint to the combined centre.
        i_com_kg_m2: i_joint - mass * com * com,
        i_joint_kg_m2: i_joint,
    }
}

/// Resolves a rig to the model's parameters (see the module doc for the effective m1, l2),
/// and validates both the rig and the result.
pub fn resolve(rig: &RigSpec) -> Result<ResolvedRig, ControlError> {
    rig.validate()?;
    let l1 = rig.link1.length_m();
    let l2_geo = rig.link2.length_m();
    let link1 = link_inertia(&rig.link1);
    let link2 = with_point_mass(&link_inertia(&rig.link2), rig.tip_mass_kg, l2_geo);
    let params = PendulumParams {
        // First moment about O: m_link1 l1/2 + m_A l1 = (m_link1 + 2 m_A) l1/2.
        m1: link1.mass_kg + 2.0 * rig.joint_mass_kg,
        m2: link2.mass_kg,
        l1,
        l2: 2.0 * link2.com_m,
        d1: rig.d1,
        d2: rig.d2,
        g: rig.g,
        i_o1: Some(link1.i_joint_kg_m2 + rig.joint_mass_kg * l1 * l1),
        i_g2: Some(link2.i_com_kg_m2),
        ..PendulumParams::default()
    };
    params.validate()?;
    Ok(ResolvedRig {
        params,
        link1,
        link2,
        link2_length_m: l2_geo,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::advance;
    use crate::{Model, Vec4};
    use pendulab_protocol::geometry::{MassLink, Material, MaterialLink};
    use std::f64::consts::PI;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
    }

    fn material(m: Material, section: Section, l: f64) -> LinkSpec {
        LinkSpec::Material(MaterialLink {
            material: m,
            section,
            length_m: l,
        })
    }

    /// (mass, first moment about the joint, ∫ρ(x² + y²) dV about the joint's z axis) by a
    /// midpoint rule over the solid: cylindrical cells (x, r, φ) for rods and tubes,
    /// Cartesian (x, y, z) for bars. Independent of the closed forms above.
    fn midpoint_volume(rho: f64, s: &Section, l: f64) -> (f64, f64, f64) {
        let nx = 2000;
        let dx = l / nx as f64;
        let (mut m, mut mx, mut i) = (0.0, 0.0, 0.0);
        // Per-slice (area, ∫y² dA) by midpoint over the section, then over x.
        let (area, iy) = match *s {
            Section::SolidRod { diameter_m } => polar(0.0, diameter_m / 2.0),
            Section::RoundTube {
                outer_diameter_m,
                wall_m,
            } => polar(outer_diameter_m / 2.0 - wall_m, outer_diameter_m / 2.0),
            Section::RectangularBar { width_m, height_m } => {
                let (ny, nz) = (400, 4);
                let (dy, dz) = (width_m / ny as f64, height_m / nz as f64);
                let (mut a, mut iy) = (0.0, 0.0);
                for j in 0..ny {
                    let y = -width_m / 2.0 + (j as f64 + 0.5) * dy;
                    for _ in 0..nz {
                        a += dy * dz;
                        iy += y * y * dy * dz;
                    }
                }
                (a, iy)
            }
        };
        for k in 0..nx {
            let x = (k as f64 + 0.5) * dx;
            m += rho * area * dx;
            mx += rho * area * x * dx;
            i += rho * (x * x * area + iy) * dx;
        }
        (m, mx, i)
    }

    fn polar(ri: f64, ro: f64) -> (f64, f64) {
        let (nr, nphi) = (400, 16);
        let (dr, dphi) = ((ro - ri) / nr as f64, 2.0 * PI / nphi as f64);
        let (mut a, mut iy) = (0.0, 0.0);
        for j in 0..nr {
            let r = ri + (j as f64 + 0.5) * dr;
            for q in 0..nphi {
                let phi = (q as f64 + 0.5) * dphi;
                let da = r * dr * dphi;
                let y = r * phi.cos();
                a += da;
                iy += y * y * da;
            }
        }
        (a, iy)
    }

    fn sections() -> [Section; 3] {
        [
            Section::SolidRod { diameter_m: 0.06 },
            Section::RoundTube {
                outer_diameter_m: 0.08,
                wall_m: 0.01,
            },
            Section::RectangularBar {
                width_m: 0.07,
                height_m: 0.02,
            },
        ]
    }

    #[test]
    fn thin_rod_closed_forms_and_parallel_axis() {
        let l = 0.3;
        let rod = link_inertia(&LinkSpec::Mass(MassLink {
            mass_kg: 0.5,
            length_m: l,
        }));
        assert!(rel(rod.i_joint_kg_m2, 0.5 * l * l / 3.0) < 1e-15);
        assert!(rel(rod.i_com_kg_m2, 0.5 * l * l / 12.0) < 1e-15);
        // A very thin aluminium rod tends to the same: m(L²/12 + d²/16) → mL²/12.
        let thin = link_inertia(&material(
            Material::Aluminium6061,
            Section::SolidRod { diameter_m: 1e-5 },
            l,
        ));
        assert!(rel(thin.i_com_kg_m2, thin.mass_kg * l * l / 12.0) < 1e-8);
        for s in sections() {
            let li = link_inertia(&material(Material::Steel, s, l));
            let parallel = li.i_com_kg_m2 + li.mass_kg * (l / 2.0) * (l / 2.0);
            assert!(rel(li.i_joint_kg_m2, parallel) < 1e-15, "{s:?}");
        }
    }

    #[test]
    fn section_closed_forms() {
        let (l, rho) = (0.3, Material::Brass.density_kg_m3());
        let (d, t, w, h) = (0.02, 0.003, 0.025, 0.01);
        let di = d - 2.0 * t;
        let cases = [
            (
                Section::SolidRod { diameter_m: d },
                PI * d * d / 4.0,
                d * d / 16.0,
            ),
            (
                Section::RoundTube {
                    outer_diameter_m: d,
                    wall_m: t,
                },
                PI * (d * d - di * di) / 4.0,
                (d * d + di * di) / 16.0,
            ),
            (
                Section::RectangularBar {
                    width_m: w,
                    height_m: h,
                },
                w * h,
                w * w / 12.0,
            ),
        ];
        for (s, area, k2) in cases {
            let li = link_inertia(&material(Material::Brass, s, l));
            let m = rho * area * l;
            assert!(rel(li.mass_kg, m) < 1e-14, "{s:?}");
            // Rod: m(L²/12 + d²/16); tube: m(L²/12 + (d² + dᵢ²)/16); bar: m(L² + w²)/12.
            assert!(
                rel(li.i_com_kg_m2, m * (l * l / 12.0 + k2)) < 1e-14,
                "{s:?}"
            );
        }
        // The bar's height lies along the joint axis: it scales mass, not the arm.
        let bar = |h: f64| {
            link_inertia(&material(
                Material::Brass,
                Section::RectangularBar {
                    width_m: w,
                    height_m: h,
                },
                l,
            ))
        };
        let (a, b) = (bar(0.01), bar(0.02));
        assert!(rel(b.i_com_kg_m2 / b.mass_kg, a.i_com_kg_m2 / a.mass_kg) < 1e-14);
    }

    #[test]
    fn closed_forms_agree_with_a_midpoint_volume_integral() {
        // Fat sections (d up to L/4) so the section's own term matters (~1–4 %).
        let l = 0.3;
        for mat in [Material::Aluminium6061, Material::Pvc] {
            for s in sections() {
                let rho = mat.density_kg_m3();
                let li = link_inertia(&material(mat, s, l));
                let (m, mx, i) = midpoint_volume(rho, &s, l);
                assert!(
                    rel(li.mass_kg, m) < 1e-6,
                    "{s:?}: mass {} vs {m}",
                    li.mass_kg
                );
                assert!(rel(li.com_m, mx / m) < 1e-6, "{s:?}");
                assert!(
                    rel(li.i_joint_kg_m2, i) < 1e-6,
                    "{s:?}: {} vs {i}",
                    li.i_joint_kg_m2
                );
                let i_com = i - m * (mx / m).powi(2);
                assert!(rel(li.i_com_kg_m2, i_com) < 1e-6, "{s:?}");
            }
        }
    }

    #[test]
    fn point_masses_resolve_to_exact_first_moments_and_inertias() {
        let l1 = 0.25;
        let l2 = 0.3;
        let s2 = Section::RoundTube {
            outer_diameter_m: 0.016,
            wall_m: 0.0015,
        };
        let rig = RigSpec {
            link1: material(
                Material::Aluminium6061,
                Section::RectangularBar {
                    width_m: 0.03,
                    height_m: 0.006,
                },
                l1,
            ),
            link2: material(Material::CarbonFibreTube, s2, l2),
            joint_mass_kg: 0.08,
            tip_mass_kg: 0.05,
            d1: 0.01,
            d2: 0.005,
            g: 9.81,
        };
        let r = resolve(&rig).unwrap();
        let p = r.params;
        let (m_a, m_t) = (rig.joint_mass_kg, rig.tip_mass_kg);
        // Link 1's first moment about O and inertia about O, point mass included.
        let first1 = r.link1.mass_kg * l1 / 2.0 + m_a * l1;
        assert!(rel(p.m1 * p.l1 / 2.0, first1) < 1e-14);
        assert!(rel(p.inertia_o1(), r.link1.i_joint_kg_m2 + m_a * l1 * l1) < 1e-14);
        // Link 2: total mass, centre of mass at l2/2 (effective), inertia about it.
        let tube = link_inertia(&material(Material::CarbonFibreTube, s2, l2));
        let m2 = tube.mass_kg + m_t;
        let c = (tube.mass_kg * l2 / 2.0 + m_t * l2) / m2;
        assert!(rel(p.m2, m2) < 1e-14 && rel(p.l2 / 2.0, c) < 1e-14);
        assert!(c > l2 / 2.0, "a tip mass moves the centre outward");
        // Steiner from each part's own centre to the combined one.
        let i_g2 =
            tube.i_com_kg_m2 + tube.mass_kg * (l2 / 2.0 - c).powi(2) + m_t * (l2 - c).powi(2);
        assert!(rel(p.inertia_g2(), i_g2) < 1e-12);
        assert_eq!(r.link2_length_m, l2);

        // Numerically: the tube's volume integral plus the tip mass, about A, equals the
        // model's inertia of link 2 about A, I_G2 + m2 (l2/2)² (the M22 of eqs. 1–5).
        let (m, _, i_a) = midpoint_volume(Material::CarbonFibreTube.density_kg_m3(), &s2, l2);
        let i_a = i_a + m_t * l2 * l2;
        assert!(rel(p.inertia_g2() + p.m2 * p.l2 * p.l2 / 4.0, i_a) < 1e-6);
        assert!(rel(p.m2, m + m_t) < 1e-6);
    }

    #[test]
    fn table1_rig_gives_table1_dynamics_and_the_effective_model_is_a_rigid_body() {
        let r = resolve(&RigSpec::default()).unwrap();
        let d = PendulumParams::default();
        assert!(rel(r.params.inertia_o1(), d.inertia_o1()) < 1e-15);
        assert!(rel(r.params.inertia_g2(), d.inertia_g2()) < 1e-15);
        assert_eq!(
            (r.params.m1, r.params.m2, r.params.l1, r.params.l2),
            (0.3, 0.5, 0.3, 0.3)
        );

        // A joint mass: the equilibrium torque must hold link 1, link 2 and the mass:
        // u0 = (m_link1/2 + m_A + m2) g l1 cos θ1, and the model's f vanishes there.
        let rig = RigSpec {
            joint_mass_kg: 0.1,
            tip_mass_kg: 0.07,
            ..RigSpec::default()
        };
        let p = resolve(&rig).unwrap().params;
        let m = Model::new(&p);
        let th1: f64 = 0.9;
        let u0 = (0.15 + 0.1 + 0.57) * 9.81 * 0.3 * th1.cos();
        assert!(rel(crate::equilibrium::u0(&m, th1), u0) < 1e-14);
        let x = Vec4::new(th1, 0.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert!(m.f(&x, u0).norm() < 1e-12);
        // Free undamped swing conserves the model's energy with the effective parameters.
        let m0 = Model::new(&PendulumParams {
            d1: 0.0,
            d2: 0.0,
            ..p
        });
        let mut x = Vec4::new(-1.0, 0.0, 0.3, 0.0);
        let e0 = m0.energy(&x);
        for _ in 0..5000 {
            x = advance(&m0, &x, 0.0, 1e-3, 1);
        }
        assert!((m0.energy(&x) - e0).abs() < 1e-6 * e0.abs().max(1.0));
    }

    #[test]
    fn invalid_rigs_are_refused_with_the_field() {
        let rig = RigSpec {
            link1: LinkSpec::Mass(MassLink {
                mass_kg: 0.0,
                length_m: 0.3,
            }),
            ..RigSpec::default()
        };
        let Err(ControlError::Invalid(e)) = resolve(&rig) else {
            panic!("a massless link is refused")
        };
        assert_eq!(e.errors[0].field, "link1.mass_kg");
    }
}
