//! Semiconductor band gaps (Eqs. 5–6, Table 1) and photon energy.

use serde::{Deserialize, Serialize};

use crate::constants::{ELEMENTARY_CHARGE_C, PLANCK_J_S, SPEED_OF_LIGHT_M_PER_S};
use crate::PhysicsError;

/// The photodiode's semiconductor.
///
/// Serde form (lower-case, externally tagged): TOML `material = "silicon"` or
/// `material = { ingaas = { gallium_fraction = 0.47 } }`; JSON `"silicon"` or
/// `{"ingaas": {"gallium_fraction": 0.47}}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Material {
    /// Crystalline silicon, Varshni relation (Eq. 5).
    Silicon,
    /// In(1−x)Ga(x)As, Sajal Paul relation (Eq. 6).
    #[serde(rename = "ingaas")]
    InGaAs {
        /// Gallium fraction x ∈ [0, 1] (0.47 for the lattice-matched DET10C).
        gallium_fraction: f64,
    },
}

impl Material {
    /// Checks the material parameters (gallium fraction finite in [0, 1]).
    pub fn validate(&self) -> Result<(), PhysicsError> {
        match self {
            Material::Silicon => Ok(()),
            Material::InGaAs { gallium_fraction } => {
                if gallium_fraction.is_finite() && (0.0..=1.0).contains(gallium_fraction) {
                    Ok(())
                } else {
                    Err(PhysicsError::out_of_range(
                        "material.ingaas.gallium_fraction",
                        *gallium_fraction,
                        "0 ≤ x ≤ 1",
                    ))
                }
            }
        }
    }
}

/// Varshni parameters E_g(T) = E_g(0) − α T² / (T + β) of one semiconductor (Table 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VarshniParams {
    /// Band gap at 0 K \[eV\].
    pub eg0_ev: f64,
    /// α \[eV/K\].
    pub alpha_ev_per_k: f64,
    /// β \[K\].
    pub beta_k: f64,
}

/// Table 1: silicon.
pub const SILICON: VarshniParams = VarshniParams {
    eg0_ev: 1.1557,
    alpha_ev_per_k: 7.021e-4,
    beta_k: 1108.0,
};
/// Table 1: gallium arsenide.
pub const GAAS: VarshniParams = VarshniParams {
    eg0_ev: 1.519,
    alpha_ev_per_k: 5.405e-4,
    beta_k: 204.0,
};
/// Table 1: indium arsenide.
pub const INAS: VarshniParams = VarshniParams {
    eg0_ev: 0.417,
    alpha_ev_per_k: 2.76e-4,
    beta_k: 93.0,
};
/// Bowing parameter of In(1−x)Ga(x)As in Eq. 6 \[eV\].
pub const INGAAS_BOWING_EV: f64 = 0.475;

impl VarshniParams {
    /// E_g(T) \[eV\] by the Varshni relation; T < 0 is read as 0 K (NaN propagates).
    pub fn bandgap_ev(&self, temperature_k: f64) -> f64 {
        let t = non_negative(temperature_k);
        self.eg0_ev - self.alpha_ev_per_k * t * t / (t + self.beta_k)
    }
}

/// Band gap E_g(T) \[eV\]: Varshni for Si (Eq. 5), Sajal Paul for InGaAs (Eq. 6).
///
/// Meant for T > 0; a negative temperature is read as 0 K rather than hitting the
/// Varshni pole at T = −β. The gallium fraction is used as given (validate the material).
pub fn bandgap_ev(material: &Material, temperature_k: f64) -> f64 {
    match material {
        Material::Silicon => SILICON.bandgap_ev(temperature_k),
        Material::InGaAs { gallium_fraction } => {
            let x = *gallium_fraction;
            let inas = INAS.bandgap_ev(temperature_k);
            let gaas = GAAS.bandgap_ev(temperature_k);
            inas + (gaas - inas) * x - INGAAS_BOWING_EV * x * (1.0 - x)
        }
    }
}

/// Photon energy E = h c / λ \[J\].
pub fn photon_energy_j(wavelength_m: f64) -> f64 {
    PLANCK_J_S * SPEED_OF_LIGHT_M_PER_S / wavelength_m
}

/// Photon rate P / (h c / λ) \[photons/s\] for an optical power at a wavelength (Eq. 14 without floor).
pub fn photon_rate_per_s(power_w: f64, wavelength_m: f64) -> f64 {
    // P λ / (h c): one division, so it stays finite for any finite power and wavelength
    power_w * wavelength_m / (PLANCK_J_S * SPEED_OF_LIGHT_M_PER_S)
}

/// External quantum efficiency η = R h c / (q λ) of a responsivity at a wavelength (≤ 1 if physical).
pub fn quantum_efficiency(responsivity_a_per_w: f64, wavelength_m: f64) -> f64 {
    responsivity_a_per_w * PLANCK_J_S * SPEED_OF_LIGHT_M_PER_S
        / (ELEMENTARY_CHARGE_C * wavelength_m)
}

/// max(x, 0) that keeps NaN as NaN (`f64::max` would turn NaN into 0 and hide it).
pub(crate) fn non_negative(x: f64) -> f64 {
    if x < 0.0 {
        0.0
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const INGAAS_047: Material = Material::InGaAs {
        gallium_fraction: 0.47,
    };

    #[test]
    fn silicon_bandgap_matches_table2_to_four_digits() {
        let eg = bandgap_ev(&Material::Silicon, 298.0);
        assert_eq!(format!("{eg:.4}"), "1.1114");
        // hand value: 1.1557 − 7.021e-4·298²/(298+1108)
        assert!((eg - (1.1557 - 7.021e-4 * 88804.0 / 1406.0)).abs() < 1e-15);
    }

    #[test]
    fn ingaas_bandgap_within_1_mev_of_table2() {
        let eg = bandgap_ev(&INGAAS_047, 298.0);
        assert!((eg - 0.7379).abs() < 1e-3, "E_g = {eg}");
        assert_eq!(format!("{eg:.4}"), "0.7385");
    }

    #[test]
    fn ingaas_end_members_are_inas_and_gaas() {
        let inas = bandgap_ev(
            &Material::InGaAs {
                gallium_fraction: 0.0,
            },
            300.0,
        );
        let gaas = bandgap_ev(
            &Material::InGaAs {
                gallium_fraction: 1.0,
            },
            300.0,
        );
        assert!((inas - INAS.bandgap_ev(300.0)).abs() < 1e-15);
        assert!((gaas - GAAS.bandgap_ev(300.0)).abs() < 1e-15);
        // 0 K gives the Table 1 value
        assert_eq!(bandgap_ev(&Material::Silicon, 0.0), 1.1557);
    }

    #[test]
    fn bandgap_decreases_with_temperature_and_is_finite_at_extremes() {
        for m in [Material::Silicon, INGAAS_047] {
            let mut prev = bandgap_ev(&m, 1.0);
            assert!(prev.is_finite());
            for t in 2..=400 {
                let eg = bandgap_ev(&m, f64::from(t));
                assert!(eg < prev && eg > 0.0, "{m:?} at {t} K");
                prev = eg;
            }
        }
        assert_eq!(bandgap_ev(&Material::Silicon, -5.0), 1.1557);
    }

    #[test]
    fn photon_energy_and_rate() {
        let e = photon_energy_j(520e-9);
        assert!((e - 3.820086e-19).abs() < 1e-24, "{e}");
        let rate = photon_rate_per_s(1e-6, 520e-9);
        assert!((rate * e - 1e-6).abs() < 1e-18);
        // 1 A/W at 1239.84 nm is 100 % quantum efficiency
        assert!((quantum_efficiency(1.0, 1239.841984e-9) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn material_serde_forms() {
        let si: Material = serde_json_like("\"silicon\"");
        assert_eq!(si, Material::Silicon);
        #[derive(Deserialize)]
        struct W {
            material: Material,
        }
        let w: W = toml::from_str("material = { ingaas = { gallium_fraction = 0.47 } }").unwrap();
        assert_eq!(w.material, INGAAS_047);
        assert!(toml::from_str::<W>("material = \"germanium\"").is_err());
        assert!(Material::InGaAs {
            gallium_fraction: 1.5
        }
        .validate()
        .is_err());
        assert!(Material::InGaAs {
            gallium_fraction: f64::NAN
        }
        .validate()
        .is_err());
    }

    fn serde_json_like(s: &str) -> Material {
        // TOML has no bare values; wrap it in a key
        #[derive(Deserialize)]
        struct W {
            m: Material,
        }
        toml::from_str::<W>(&format!("m = {s}")).unwrap().m
    }
}
